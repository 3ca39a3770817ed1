"""cull on the medium synthetic scene: removal, measured error, speed against raw Embree.

    python bench/bench_cull.py [--scene DIR] [--mesh LOD.ply] [--views 1000] [--stride 2]
                               [--out bench_cull.json]

The input is lod's output for the scene (``--mesh``; without it, lod runs first at its
defaults, which takes a few minutes on medium). In one run:

1. ``cull`` at its defaults with ``--validate VIEWS`` at pixel stride STRIDE, timed as a
   whole (the target: cull plus the 1000-view validation within 5 minutes);
2. the same sampling again (same seed, so the same rays) with every ray batch recorded,
   then those rays cast by raw embreex (``scene.run`` in the same batches on the same
   number of threads): the sampler's throughput as a share of the raw kernel's, and its two
   factors: Embree's share of the sampler's worker time (the rest is the sampler's own work)
   and Embree's speed inside the sampler against raw's on the same rays;
3. the error against the sampling budget: cull with random phases of 1M .. the default
   rays, each result validated from the same eye points as step 1 — the run time vs
   missing pixels trade-off a user tunes with ``--rays``.
"""

import argparse
import json
import resource
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from _common import scene_folder


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def by_group(first, adaptive, join, named=3):
    """Per-phase values regrouped as the benchmark reports them: ``first`` for the corner and
    random phases together (their tasks share one stream, so their batches interleave), the
    first ``named`` of ``adaptive`` (one value per adaptive phase) each on its own, the
    rest joined."""
    rest = adaptive[named:]
    return [first] + list(adaptive[:named]) + ([join(rest)] if rest else [])


def phase_groups(recorded, phases):
    """The recorded ray batches cut by phase and grouped by :func:`by_group`: [(name,
    batches)]. Batches are recorded in the order they are cast, and no phase starts before
    the one before it ends."""
    cut, it = [], iter(recorded)
    for size in [phases[0]["rays"] + phases[1]["rays"]] + [p["rays"] for p in phases[2:]]:
        grp, acc = [], 0
        while acc < size:
            b = next(it)
            grp.append(b)
            acc += len(b[0])
        cut.append([b for b in grp if len(b[0])])
    names = by_group("corners+random", [f"adaptive {p['phase']}" for p in phases[2:]],
                     lambda ls: f"{len(ls)} more adaptive")
    return list(zip(names, by_group(cut[0], cut[1:], lambda lists: [b for lst in lists for b in lst]), strict=True))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="a synthetic scene folder (default: synthesise medium)")
    ap.add_argument("--mesh", default=None, help="lod's output for the scene (default: run lod)")
    ap.add_argument("--views", type=int, default=1000, help="validation eye points")
    ap.add_argument("--stride", type=int, default=2, help="validation pixel stride (counts scaled by stride²)")
    ap.add_argument("--curve-views", type=int, default=200, help="eye points for the budget curve")
    ap.add_argument("--repeat", type=int, default=5, help="throughput runs (the best of each side is kept)")
    ap.add_argument("--out", default="bench_cull.json")
    args = ap.parse_args(argv)

    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    from meshprep.core.room import RoomBox
    from meshprep.cull import cull
    from meshprep.cull.caster import VisibilityCaster, window_in_frame
    from meshprep.cull.sampler import RAYS_PER_PIXEL
    from meshprep.cull.validation import summarise_validation, validate, validation_eyes
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh

    folder = scene_folder(args.scene, "medium")
    scene = load_scene(folder / "scene.toml")
    mesh_path = args.mesh
    if mesh_path is None:
        from meshprep.pipelines.command import run_files

        mesh_path = str(Path(folder) / "lod.ply")
        t = time.perf_counter()
        run_files("lod", {"scene": folder / "scene.toml"}, {"mesh": mesh_path})
        print(f"lod: {time.perf_counter() - t:.1f} s", flush=True)
    mesh = load_mesh(mesh_path)
    pixels = sum(w.pixels[0] * w.pixels[1] for w in scene.windows)
    rays = RAYS_PER_PIXEL * pixels
    print(f"input: {mesh.n_faces:,} triangles; {len(scene.windows)} windows, {pixels:,} pixels; "
          f"random phase {rays:,} rays", flush=True)
    result = {"input_triangles": mesh.n_faces, "windows": len(scene.windows), "window_pixels": pixels}

    # load the compiled kernels once (numba's cache; a user pays this once per process)
    t = time.perf_counter()
    small, _, _ = mesh.submesh(np.arange(mesh.n_faces) < 20_000)
    cull(small, scene.room, scene.windows, random_rays=100_000, validate=1, pixel_stride=8)
    result["kernel_warm_up_seconds"] = round(time.perf_counter() - t, 2)

    # 1. the stage with its validation, timed as a whole
    t = time.perf_counter()
    res = cull(mesh, scene.room, scene.windows, random_rays=rays, validate=args.views,
               pixel_stride=args.stride)
    t_total = time.perf_counter() - t
    rep = res.report
    v = rep["validation"]
    result["cull"] = {k: rep[k] for k in ("output_triangles", "removed_fraction", "passes", "ring")}
    result["cull"]["sampling"] = {k: rep["sampling"][k] for k in ("rays", "seconds", "rays_per_second", "threads",
                                                                  "rays_through_back_faces")}
    result["cull"]["phases"] = len(rep["sampling"]["phases"])
    result["validation"] = v
    result["seconds_cull_and_validation"] = round(t_total, 2)
    print(f"cull: {mesh.n_faces:,} -> {rep['output_triangles']:,} ({100 * rep['removed_fraction']:.1f} % removed); "
          f"sampling {rep['sampling']['rays']:,} rays in {rep['sampling']['seconds']:.1f} s; "
          f"validation {v['views']} views (stride {v['pixel_stride']}) in {v['seconds']:.1f} s: missing px per view "
          f"mean {v['mean_missing_px']:.3f}, max {v['max_missing_px']:.0f}; total {t_total:.1f} s", flush=True)

    # 2. throughput against raw embreex on the very same rays (best of --repeat, interleaved)
    recorded = []
    again = cull(mesh, scene.room, scene.windows, random_rays=rays, record=recorded)
    assert np.array_equal(again.kept, res.kept), "same seed, same result"
    shift = np.asarray(scene.room.center)
    raw = rtcore_scene.EmbreeScene()
    TriangleMesh(raw, np.ascontiguousarray(mesh.vertices - shift, np.float32), np.ascontiguousarray(mesh.faces, np.int32))
    raw.run(np.zeros((1, 3), np.float32), np.full((1, 3), 0.577, np.float32))  # build the BVH first
    batches = [b for b in recorded if len(b[0])]
    threads = rep["sampling"]["threads"]
    n_rays = sum(len(b[0]) for b in batches)
    groups = phase_groups(recorded, again.report["sampling"]["phases"])
    t_raw, t_sampler = [], []
    e_raw, e_sampler, shares = [], [], []  # thread-seconds inside Embree; the sampler's Embree share

    def raw_timed(b):
        t = time.perf_counter()
        raw.run(b[0], b[1])
        return time.perf_counter() - t

    g_raw, g_sampler = [[] for _ in groups], [[] for _ in groups]
    with ThreadPoolExecutor(threads) as pool:
        for _ in range(args.repeat):
            t = time.perf_counter()
            e_raw.append(sum(pool.map(raw_timed, batches)))
            t_raw.append(time.perf_counter() - t)
            phases = cull(mesh, scene.room, scene.windows, random_rays=rays).report["sampling"]
            t_sampler.append(phases["seconds"])
            e_sampler.append(phases["embree_thread_seconds"])
            shares.append(phases["embree_share"])
            # phase by phase: raw on each phase's batches alone (a barrier between phases, as the
            # sampler has), against the sampler's own time for that phase
            for g, (_, grp) in enumerate(groups):
                t = time.perf_counter()
                list(pool.map(lambda b: raw.run(b[0], b[1]), grp))
                g_raw[g].append(time.perf_counter() - t)
            s = [p["seconds"] for p in phases["phases"]]
            own = by_group(s[0] + s[1], s[2:], sum)  # the same phases as recorded: the same seed
            for g, s in enumerate(own):
                g_sampler[g].append(s)
    sampling_s, raw_s = min(t_sampler), min(t_raw)
    pairs = [r / s for r, s in zip(t_raw, t_sampler)]  # each sampler run against the raw run just before it
    result["throughput"] = {
        "rays": n_rays, "sampling_seconds": sampling_s, "raw_embreex_seconds": round(raw_s, 3),
        "sampling_seconds_all": t_sampler, "raw_seconds_all": [round(x, 3) for x in t_raw],
        "sampling_rays_per_second": n_rays / sampling_s, "raw_rays_per_second": n_rays / raw_s,
        "ratio": raw_s / sampling_s, "threads": threads,
        "pair_ratios": [round(x, 3) for x in pairs], "pair_ratio_median": float(np.median(pairs)),
        # the ratio's two factors, run by run: Embree's share of the sampler's worker time, and
        # Embree's speed inside the sampler against raw's on the same rays (thread-seconds)
        "embree_share": [round(x, 4) for x in shares], "embree_share_median": float(np.median(shares)),
        "embree_speed_in_sampler": [round(r / e, 4) for r, e in zip(e_raw, e_sampler)],
        "embree_speed_in_sampler_median": float(np.median([r / e for r, e in zip(e_raw, e_sampler)])),
        "note": "ratio: best of the runs for each; pair ratios: each sampler run against the raw run just before "
                "it. The sampler's wall time covers ray generation, the casts (with continuation through back "
                "faces), hit reduction and phase bookkeeping; raw is scene.run alone on the recorded primary rays "
                "in the same batches",
    }
    per_phase = []
    for g, (name, grp) in enumerate(groups):
        r_best, s_best = min(g_raw[g]), min(g_sampler[g])
        per_phase.append({"phase": name, "rays": sum(len(b[0]) for b in grp), "raw_seconds": round(r_best, 3),
                          "sampling_seconds": s_best, "ratio": round(r_best / s_best, 3) if s_best > 0 else None})
    result["throughput"]["per_phase"] = per_phase
    del recorded, batches, groups
    print(f"throughput: sampler {n_rays / sampling_s / 1e6:.2f} M rays/s, raw embreex {n_rays / raw_s / 1e6:.2f} M rays/s "
          f"({threads} threads): ratio {result['throughput']['ratio']:.3f} (best of {args.repeat} each); "
          f"run by run {result['throughput']['pair_ratios']}, median {result['throughput']['pair_ratio_median']:.3f}",
          flush=True)
    tp = result["throughput"]
    print(f"  Embree's share of the sampler's worker time {tp['embree_share_median']:.3f} (median; run by run "
          f"{tp['embree_share']}), Embree inside the sampler at {tp['embree_speed_in_sampler_median']:.3f} of raw's "
          f"speed on the same rays (thread-seconds; {tp['embree_speed_in_sampler']}): the ratio is about their "
          f"product, {tp['embree_share_median'] * tp['embree_speed_in_sampler_median']:.3f}", flush=True)
    print("  phase by phase (best of each; the sampler's time for a phase covers building, casting, reducing "
          "and merging it):")
    for row in per_phase:
        ratio = f"{row['ratio']:.3f}" if row["ratio"] is not None else "-"
        print(f"  {row['phase']:>14} {row['rays']:>12,} rays  raw {row['raw_seconds']:7.3f} s  "
              f"sampler {row['sampling_seconds']:7.3f} s  ratio {ratio}")

    # 3. error against sampling budget, validated from the same eyes
    budgets = [b for b in (1_000_000, 2_000_000, 4_000_000, 8_000_000, 16_000_000, 32_000_000) if b < rays] + [rays]
    masks, rows = [], []
    for b in budgets:
        t = time.perf_counter()
        r = cull(mesh, scene.room, scene.windows, random_rays=b)
        rows.append({"random_rays": b, "rays": r.report["sampling"]["rays"], "kept_faces": int(r.kept.sum()),
                     "cull_seconds": round(time.perf_counter() - t, 2)})
        masks.append(r.kept)
    box_l = RoomBox(np.asarray(scene.room.min) - shift, np.asarray(scene.room.max) - shift)
    frames = [window_in_frame(w, shift) for w in scene.windows]
    V = mesh.vertices - shift
    caster = VisibilityCaster(V, mesh.faces, mesh.n_faces, float(np.ptp(np.vstack([V, box_l.corners()]), axis=0).max()))
    try:
        eyes = validation_eyes(box_l, args.curve_views, seed=0)
        val = validate(caster, masks, frames, eyes, args.stride)
    finally:
        caster.close()
    for k, row in enumerate(rows):
        s = summarise_validation(val, k, frames, eyes + shift, args.stride)
        row.update(mean_missing_px=s["mean_missing_px"], max_missing_px=s["max_missing_px"],
                   views=s["views"])
    result["error_curve"] = rows
    result["peak_memory_mb"] = round(peak_mb(), 1)
    print(f"\nerror against sampling budget ({args.curve_views} eye points, stride {args.stride}):")
    print(f"{'random rays':>12} {'rays cast':>12} {'kept faces':>11} {'cull s':>7} {'mean px':>8} {'max px':>7}")
    for row in rows:
        print(f"{row['random_rays']:>12,} {row['rays']:>12,} {row['kept_faces']:>11,} {row['cull_seconds']:>7.1f} "
              f"{row['mean_missing_px']:>8.3f} {row['max_missing_px']:>7.0f}")
    print(f"peak memory {result['peak_memory_mb']:.0f} MB")
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    targets = {"removed >= 50 %": rep["removed_fraction"] >= 0.5, "mean missing <= 1 px": v["mean_missing_px"] <= 1,
               "max missing <= 50 px": v["max_missing_px"] <= 50,
               "throughput >= 90 % of raw": result["throughput"]["ratio"] >= 0.9,
               "cull + validation <= 300 s": t_total <= 300}
    for name, ok in targets.items():
        print(f"  {'met   ' if ok else 'MISSED'} {name}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
