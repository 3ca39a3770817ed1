"""Stage 6, ``bake``: the per-vertex lighting invariants — shadow bits per sun step
(:mod:`.shadows`, :mod:`.shadowkernels`), continuous shadow times (:mod:`.shadowtimes`), a soft
sun (:mod:`.softsun`), SH transfer with interreflections (:mod:`.transfer`), bounced sunlight
(:mod:`.sunbounce`) and refinement where the light changes (:mod:`.refine`)."""
