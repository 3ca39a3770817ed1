"""Stage 1, ``split``: CAD filler geometry repaired against the scan (:mod:`.repair`)."""
