"""Stage 2, ``lod``: distance-banded static level of detail around the room — one enforced lod, a
chunk at a time (:mod:`.stream`), a mesh in memory as its one chunk or meshoptimizer alone
(:mod:`.model`), the bands, tiles, enforcement of a piece and schedulers they share
(:mod:`.bands`), the adapter to meshoptimizer's simplifier (:mod:`.meshopt`) and the tiles as a
cluster's tasks (:mod:`.tasks`)."""
