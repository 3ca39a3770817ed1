"""Stage 4, ``buffers``: a mesh cut into spatially compact, ≤ 20k-triangle render buffers
(:mod:`.cut`)."""
