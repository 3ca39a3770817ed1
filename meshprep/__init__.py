"""meshprep: prepare huge scanned models and a day of HDR skies for real-time, pre-lit display.

Array functions live in :mod:`meshprep` (geometry) and :mod:`meshprep.shading` (light);
stages that compose them live in :mod:`meshprep.pipelines`; :mod:`meshprep.synthetic` writes
the synthetic scene; :mod:`meshprep.cli` is the command line, on top of them all.
"""

__version__ = "0.1.0"
