"""The refine stage: the culled mesh refined where its direct light changes over the day
(:mod:`meshprep.bake.refine`), before the buffers are cut from it — so that bake bakes the
buffers the buffers stage cut and never cuts them itself. Off in ``meshprep run`` unless
``--refine`` is given; then buffers and bake take its mesh instead of cull's."""

import time

import numpy as np

from meshprep.bake.refine import refine
from meshprep.bake.shadows import shadow_bits
from meshprep.core.rays import EmbreeRays


def refine_stage(inputs, params, progress):
    """inputs: ``mesh`` (the runtime mesh, cull's), ``scene``, ``lapse`` (the sky stage's
    table: the shadow steps' sun), the full-resolution occluders ``chunks``, ``ground``,
    ``filler``; outputs: ``mesh`` (refined)."""
    t0 = time.perf_counter()
    scene, mesh, lapse = inputs["scene"], inputs["mesh"], inputs["lapse"]
    scene.check_model_bounds(mesh.bounds(), name=mesh.name)
    per = lapse["sky_per_step"]
    steps = np.array([e["sun_direction_enu"] for e in lapse["entries"][::per]], np.float64)
    sun_rgb = np.array([e["sun_irradiance_rgb"] for e in lapse["entries"][::per]], np.float64)
    occluding = [*inputs["chunks"], inputs["ground"], inputs["filler"]]
    rays = EmbreeRays(occluding, params["threads"])
    del occluding  # Embree holds its own float32 copy
    try:
        with progress.task("refining where the light changes", total=1) as advance:
            refined, report = refine(mesh, steps, sun_rgb, lambda V, N: shadow_bits(V, N, steps, rays)[0],
                                     budget=params["refine_budget"])
            advance()
    finally:
        rays.close()
    report = {"stage": "refine", **report, "threads": rays.threads, "seconds": round(time.perf_counter() - t0, 3)}
    return {"mesh": refined}, report


def refine_summary(r):
    return (f"+{r['triangles_added']:,} triangles where the light changes (predicted error "
            f"-{100 * r['predicted_error_reduction']:.0f} %)")
