"""Room visibility culling: remove every face that no point of the room box can see through
a window, and measure what that removal costs in pixels.

Three passes, cheapest and exact first:

1. **back-facing** — a face whose plane has all 8 box corners behind it (by more than a
   scale-aware epsilon) is back-facing from every eye in the box;
2. **outside the shafts** — a face with all three corners behind one bounding plane of the
   shaft from the box through each window (``room.shaft``) cannot be reached by any
   segment from the box through a window;
3. **occluded** — from-region visibility sampling with Embree: rays from the box corners and
   from random box points through the windows, then adaptive phases around the faces each
   phase found (neighbourhood rays from the eye that found a face and from other eyes, and
   rays just past their silhouette edges from the box corners, after Guided Visibility
   Sampling, Wonka et al. 2006), until a phase finds fewer new faces than a threshold. A
   ring of ``k`` vertex-adjacent faces around the faces found is kept as a safety margin.

The viewer renders single-sided (back faces culled), the way the runtime draws the baked
buffers: a ray that meets a face from behind goes on through it, both in the sampler and in
the validation. ``double_sided`` turns the back-face pass off and counts hits on either side.

Everything is computed in a frame centred on the room box (float64), and Embree gets
float32 coordinates in that frame, so that georeferenced scenes (10^6 m) cull the same as at
the origin.

The modules, one concept each: :mod:`~meshprep.cull.exact` (the exact passes),
:mod:`~meshprep.cull.adjacency` (neighbours and rings), :mod:`~meshprep.cull.caster` (the
Embree scene and the hit counting), :mod:`~meshprep.cull.sampler` (the visibility
sampler), :mod:`~meshprep.cull.validation` (the analyser: missing pixels), and their
compiled loops in :mod:`~meshprep.cull.kernels`; :func:`cull` composes them.
"""

import time
from dataclasses import dataclass

import numpy as np

from meshprep.core.mesh import weld_arrays
from meshprep.core.room import RoomBox, shaft
from meshprep.cull import adjacency, validation
from meshprep.cull.adjacency import face_neighbours
from meshprep.cull.caster import VisibilityCaster, window_in_frame
from meshprep.cull.exact import backfacing, outside_shafts, scale_epsilon
from meshprep.cull.sampler import RAYS_PER_PIXEL, VisibilitySampler

#: passes that remove faces, in order; the report and the pictures use these names
PASSES = ("backface", "shaft", "occluded")


@dataclass
class CullResult:
    kept: np.ndarray  # (n_faces,) bool
    removed_by: np.ndarray  # (n_faces,) int8: -1 kept, else index into PASSES
    hits: np.ndarray  # (n_faces,) int64
    ring_added: np.ndarray  # (n_faces,) bool
    report: dict
    validation: dict | None = None


def cull(mesh, box, windows, occluders=(), double_sided=False, random_rays=None, min_new=None, ring=1,
         seed=0, validate=0, pixel_stride=1, max_phases=64, threads=None, progress=None,
         curve=False, record=None, cluster=None):
    """Cull ``mesh`` (a Mesh) for eyes in ``box`` (RoomBox) looking through ``windows``.

    Parameters
    ----------
    occluders : meshes that block rays but are neither culled nor output
    double_sided : count faces seen from either side (no back-face pass)
    random_rays : rays of the random phase (default :data:`~meshprep.cull.sampler.RAYS_PER_PIXEL` per
        window pixel)
    min_new : stop when an adaptive phase finds fewer new faces (default 1: when one finds
        nothing new)
    ring : vertex-adjacent rings kept around the faces found
    validate : random eye points (independent of the sampler's) for the error measure,
        each seen through every window at every ``pixel_stride``-th pixel each way
    curve : also validate the result as it stood after each phase (rays vs missing pixels)
    record : a list to receive every sampling batch as (origins, directions) float32 in the
        local frame (benchmarks re-cast them with raw Embree)
    cluster : a :class:`meshprep.infra.cluster.Cluster`: the sampling batches run as its tasks
        (:class:`meshprep.cull.tasks.SamplerTasks`), with the same kept faces; the exact passes,
        the ring and the validation stay here

    Returns
    -------
    CullResult
    """
    t_start = time.perf_counter()
    timings = {}
    n = mesh.n_faces
    shift = np.asarray(box.center, np.float64)
    V = mesh.vertices - shift
    F = mesh.faces
    box_l = RoomBox(np.asarray(box.min, np.float64) - shift, np.asarray(box.max, np.float64) - shift)
    frames = [window_in_frame(w, shift) for w in windows]
    eps = scale_epsilon(box_l, V)
    if random_rays is None:
        random_rays = RAYS_PER_PIXEL * sum(w.pixels[0] * w.pixels[1] for w in windows)

    removed_by = np.full(n, -1, np.int8)
    t0 = time.perf_counter()
    if not double_sided:
        back = backfacing(V, F, box_l, eps)
        removed_by[back] = 0
    timings["backface"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    shafts = [shaft(box_l, f) for f in frames]
    out = outside_shafts(V, F, shafts, eps) & (removed_by < 0)
    removed_by[out] = 1
    timings["shaft"] = time.perf_counter() - t0
    candidates = removed_by < 0
    if progress:
        progress(1)

    # the ray scene: the whole mesh (faces removed by the exact passes still block rays:
    # hits on them from behind pass through) and the occluders
    t0 = time.perf_counter()
    parts_V = [V] + [o.vertices - shift for o in occluders]
    offsets = np.cumsum([0] + [len(p) for p in parts_V[:-1]])
    all_V = np.concatenate(parts_V)
    all_F = np.concatenate([F] + [o.faces + off for o, off in zip(occluders, offsets[1:])])
    extent = float(np.max(np.ptp(np.concatenate([all_V, box_l.corners()]), axis=0)))
    caster = VisibilityCaster(all_V, all_F, n, extent, double_sided, threads, box=box_l)
    _, Fw, _ = weld_arrays(V, F)
    neighbours = face_neighbours(Fw)
    timings["setup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    remote = None
    try:
        if cluster is not None:
            from meshprep.cull.tasks import SamplerTasks

            remote = SamplerTasks(cluster, all_V, all_F, n, len(V), extent, double_sided, box_l, frames, neighbours,
                                  seed, progress)
        sampler = VisibilitySampler(caster, box_l, frames, V, F, neighbours, seed, record, remote)
        if min_new is None:
            min_new = 1
        state = sampler.run(random_rays, min_new, max_phases, progress=progress if remote is None else None)
        timings["sampling"] = time.perf_counter() - t0
        sampling_rays = caster.rays_cast
        embree_s = caster.embree_seconds() if remote is None else remote.embree_seconds
        if remote is not None:
            caster.continued = remote.continued
        workers = caster.threads if remote is None else cluster.workers
        found = state.visible & candidates
        if (state.visible & ~candidates).any():  # cannot happen for an exact pass: say so
            raise AssertionError(f"{int((state.visible & ~candidates).sum())} faces hit by rays were removed by "
                                 "an exact pass")
        kept = adjacency.ring(Fw, found, ring, allowed=candidates)
        ring_added = kept & ~found
        removed_by[candidates & ~kept] = 2

        report = {
            "stage": "cull",
            "input_triangles": int(n),
            "output_triangles": int(kept.sum()),
            "removed_fraction": float(1 - kept.sum() / max(n, 1)),
            "double_sided": bool(double_sided),
            "epsilon_m": eps,
            "passes": [],
            "ring": {"k": int(ring), "added": int(ring_added.sum())},
            "sampling": {
                "seed": int(seed), "random_rays": int(random_rays), "min_new_faces": int(min_new),
                "rays": int(sampling_rays), "rays_through_back_faces": int(caster.continued),
                "seconds": round(timings["sampling"], 3),
                "rays_per_second": float(sampling_rays / max(timings["sampling"], 1e-9)),
                "threads": int(workers),
                # Embree's share of the workers' time; the rest is building rays, counting hits
                # and phase bookkeeping (and a thread waiting for the other at a phase's end)
                "embree_thread_seconds": round(embree_s, 3),
                "embree_share": float(embree_s / max(workers * timings["sampling"], 1e-9)),
                "phases": state.history,
                "faces_found": int(found.sum()),
            },
        }
        left = n
        for k, name in enumerate(PASSES):
            r = int((removed_by == k).sum())
            report["passes"].append({"pass": name, "faces_in": left, "removed": r, "faces_out": left - r,
                                     "seconds": round(timings.get(name, timings["sampling"]), 3)})
            left -= r
        measured = None
        if validate:
            t0 = time.perf_counter()
            eyes = validation.validation_eyes(box_l, validate, seed)
            masks = [kept]
            if curve:
                masks += _phase_masks(state, Fw, ring, candidates)
            res = validation.validate(caster, masks, frames, eyes, pixel_stride)
            measured = res
            eyes_world = eyes + shift
            report["validation"] = validation.summarise_validation(res, 0, frames, eyes_world, pixel_stride)
            report["validation"]["seconds"] = round(time.perf_counter() - t0, 3)
            if curve:
                cum = np.cumsum([h["rays"] for h in state.history])
                report["error_curve"] = []
                for k in range(1, len(masks)):
                    s = validation.summarise_validation(res, k, frames, eyes_world, pixel_stride)
                    report["error_curve"].append({"after_phase": k - 1, "rays": int(cum[k - 1]),
                                                  "kept_faces": int(masks[k].sum()),
                                                  "mean_missing_px": s["mean_missing_px"],
                                                  "max_missing_px": s["max_missing_px"]})
        if remote is not None:
            report["sampling"]["cluster"] = remote.report()
    finally:
        caster.close()
        if remote is not None:
            remote.close()
    report["seconds"] = round(time.perf_counter() - t_start, 3)
    return CullResult(kept, removed_by, state.hits, ring_added, report, measured)


def _phase_masks(state, Fw, ring, candidates):
    """The kept set as it stood after each sampling phase (for the error curve)."""
    masks = []
    for k in range(len(state.history)):
        found = (state.phase >= 0) & (state.phase <= k) & candidates
        masks.append(adjacency.ring(Fw, found, ring, allowed=candidates))
    return masks
