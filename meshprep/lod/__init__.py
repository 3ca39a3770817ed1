"""Stage 2, ``lod``: distance-banded static level of detail around the room — the bands, tiles,
enforcement and seams (:mod:`.bands`), the streamed path a chunk at a time (:mod:`.stream`),
and the adapter to meshoptimizer's simplifier (:mod:`.meshopt`)."""
