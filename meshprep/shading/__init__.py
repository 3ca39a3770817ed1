"""Light: sun ephemeris, HDR sky probes and their mappings (and, as they are built, sky SH,
shadow masks, SH transfer and the per-vertex shader)."""
