"""lod's simplification against raw meshoptimizer and the peers, on a 2M-triangle input.

    python bench/bench_lod.py [--scene DIR] [--out bench_lod.json]

The input is the medium synthetic temple (about 2M triangles, chunks welded). First lod
runs as the stage does (1 pixel, measured bound enforced, streamed: the chunks read one at a
time, a tile at a time; and the scan's chunks joined in memory, one chunk, as ``--no-stream``
reads them, beside it), against one raw meshoptimizer pass over the same bands, each band
re-measured by pymeshlab; then every simplifier is asked for the count lod gives the welded
chunks as one mesh (:func:`meshprep.lod.model.lod`) in one run:

- meshprep lod, one pass (bands, locked borders, attributes) at the error that gave it;
- raw meshoptimizer ``simplify`` on the whole mesh (target count, locked border);
- raw meshoptimizer ``simplify_with_attributes`` with the same attributes and weights;
- fast-simplification (``simplify`` to the target reduction);
- pymeshlab quadric edge collapse (``meshing_decimation_quadric_edge_collapse``).

Each with its wall time and its two-sided sampled Hausdorff distance to the input
(pymeshlab). The ratio asked for is lod's pass against raw meshoptimizer doing the same
work (with attributes); against plain ``simplify`` it is printed too.
"""

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
from _common import dense_distance, hausdorff, scene_folder


def scene_targets(folder, repeat=1, whole=True):
    """lod as ``meshprep lod`` runs it on the whole scene (the scan's chunks, split's repaired
    filler, the ground), enforced: streamed (the stage's default: the chunks read one at a
    time, a tile at a time) on 1 and 2 threads, and the scan's chunks joined in memory and read
    as one chunk on 2 threads (``--no-stream``) beside it; one raw meshoptimizer pass over the same bands at
    the streamed output's counts; every band's two-sided distance re-measured with pymeshlab
    and densely with libigl (:func:`_common.dense_distance`)
    (another library and sampling than lod's). Returns the figures.

    libigl is given one thread, as ``meshprep lod --threads 1`` gives it: the one-thread run is
    one core (libigl reads it once a process; the two-thread runs' worker processes are one
    thread each anyway)."""
    import os

    os.environ.setdefault("IGL_NUM_THREADS", "1")
    import meshoptimizer

    from meshprep.core.mesh import concatenate, weld
    from meshprep.core.normals import vertex_normals
    from meshprep.formats.manifest import load_scene
    from meshprep.lod.bands import _compact, face_room_distance
    from meshprep.lod.meshopt import simplify
    from meshprep.lod.stream import lod_streamed, read_model, worker_processes
    from meshprep.pipelines.artefacts import scene_part
    from meshprep.pipelines.lod import scene_model
    from meshprep.pipelines.stages import REGISTRY

    scene = load_scene(folder / "scene.toml")
    chunks = scene_part(scene, "chunks")
    fixed, _ = REGISTRY["split"]({"filler": scene_part(scene, "filler"), "scan": chunks})
    ground = scene_part(scene, "ground")
    runs = {}
    for threads in (1, 2):
        best = None
        for _ in range(repeat):
            t = time.perf_counter()
            # as the stage runs it: on two threads the same two worker processes read the
            # chunks, then simplify the tiles
            with worker_processes(threads) as workers, \
                    read_model(scene.room, chunks, fixed["filler"], ground, workers=workers) as store:
                out, _, out_band, rep = lod_streamed(store, scene.windows, threads=threads, workers=workers)
            s = time.perf_counter() - t
            best = s if best is None else min(best, s)
        runs[threads] = (best, out, out_band, rep)
        print(f"lod streamed, {threads} thread(s): {best:.1f} s (reading {rep['stream']['read_seconds']:.1f} s), "
              f"{rep['input_triangles']:,} -> {out.n_faces:,}", flush=True)
    seconds, out, out_band, rep = runs[2]
    same = bool(np.array_equal(runs[1][1].faces, out.faces) and np.array_equal(runs[1][1].vertices, out.vertices))
    mesh, _, _ = scene_model(scene, chunks, ground, fixed["filler"])
    print(f"scene: {mesh.n_faces:,} triangles", flush=True)
    whole_row = None
    if whole:
        t = time.perf_counter()
        scan, _ = weld(concatenate(list(chunks), name="chunks"))
        with worker_processes(2) as workers, \
                read_model(scene.room, [scan], fixed["filler"], ground, workers=workers) as store:
            w_out, _, _, w_rep = lod_streamed(store, scene.windows, threads=2, workers=workers)
        w_s = time.perf_counter() - t
        whole_row = {"seconds_2_threads": round(w_s, 3), "output_triangles": int(w_out.n_faces)}
        print(f"lod, the scan's chunks joined (--no-stream), 2 threads: {w_s:.1f} s, -> {w_out.n_faces:,}",
              flush=True)
    # one raw meshoptimizer pass over the same bands, each to the enforced band's output count
    limits = np.array([b["distance_m"][0] for b in rep["bands"]] + [np.inf])
    band = np.searchsorted(limits, face_room_distance(mesh, scene.room), side="right") - 1
    V32 = np.ascontiguousarray(mesh.vertices - mesh.vertices.mean(axis=0), np.float32)
    attrs = np.hstack([mesh.albedo, vertex_normals(mesh.vertices, mesh.faces)]).astype(np.float32)
    opts = meshoptimizer.SIMPLIFY_LOCK_BORDER
    raw_runs = []
    for _ in range(max(repeat, 1)):  # the best of as many runs as lod's
        raw_s = 0.0
        for k, b in enumerate(rep["bands"]):
            F = mesh.faces[band == k]
            if not len(F) or b["triangles_out"] == len(F):
                continue
            keep, local = np.unique(F, return_inverse=True)
            err = b["target_error_m"]
            w = np.array([err / 0.05] * 3 + [err / 0.25] * 3, np.float32)
            t = time.perf_counter()
            simplify(local.reshape(-1, 3), V32[keep], 1.0, attrs[keep], w, options=opts,
                     target_triangles=b["triangles_out"])
            raw_s += time.perf_counter() - t
        raw_runs.append(raw_s)
    raw_s = min(raw_runs)
    print(f"raw meshoptimizer, the same bands to the same counts: {raw_s:.2f} s", flush=True)
    bands = []
    for k, b in enumerate(rep["bands"]):
        a = _compact(mesh.vertices, mesh.faces[band == k]) if (band == k).any() else None
        if a is None or b["target_error_m"] == 0:
            continue
        s = _compact(out.vertices, out.faces[out_band == b["band"]])
        h = hausdorff(a, s)
        dense = max(dense_distance(a, s, steps=4), dense_distance(s, a, steps=12))  # 15 and 91 points a face
        bands.append({"band": k, "target_m": b["target_error_m"], "pymeshlab_hausdorff_m": float(max(h[0], h[1])),
                      "dense_libigl_m": dense, "lod_measured_m": b.get("hausdorff_m"),
                      "within": bool(max(h[0], h[1], dense) <= b["target_error_m"]),
                      "triangles_in": b["triangles_in"], "at_target": b.get("triangles_at_target"),
                      "out": b["triangles_out"], "locked_vertices": b.get("locked_vertices"),
                      "certified_area_share": b.get("certified_area_share")})
        print(json.dumps(bands[-1]), flush=True)
    return {"input_triangles": int(mesh.n_faces), "output_triangles": int(out.n_faces),
            "triangles_at_target": rep["triangles_at_target"], "reduction": round(mesh.n_faces / out.n_faces, 3),
            "seconds_1_thread": round(runs[1][0], 3), "seconds_2_threads": round(seconds, 3),
            "speedup_1_to_2_threads": round(runs[1][0] / seconds, 3), "same_result_1_and_2_threads": same,
            "stream": rep["stream"], "whole_model": whole_row,
            "raw_meshoptimizer_same_counts_seconds": round(raw_s, 3), "ratio_to_raw": round(seconds / raw_s, 2),
            "bands": bands, "every_band_within": all(b["within"] for b in bands)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="a synthetic scene folder (default: synthesise medium)")
    ap.add_argument("--out", default="bench_lod.json")
    ap.add_argument("--skip-pymeshlab", action="store_true", help="pymeshlab takes about 25 s per 2M triangles")
    ap.add_argument("--repeat", type=int, default=3, help="timing runs per method (the best is kept)")
    ap.add_argument("--skip-peers", action="store_true", help="only lod on the whole scene (the targets)")
    args = ap.parse_args(argv)

    import meshoptimizer

    from meshprep.core.mesh import Mesh, concatenate
    from meshprep.core.normals import vertex_normals
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh
    from meshprep.lod.bands import _compact, pixel_angle, simplify_bands
    from meshprep.lod.meshopt import simplify
    from meshprep.lod.model import lod
    from meshprep.split.repair import weld

    folder = scene_folder(args.scene, "medium")
    targets = scene_targets(folder)
    if args.skip_peers:
        Path(args.out).write_text(json.dumps({"scene": targets}, indent=2))
        return 0
    scene = load_scene(folder / "scene.toml")
    mesh, _ = weld(concatenate([load_mesh(p) for p in scene.model.chunks]))
    print(f"input: {mesh.n_faces:,} triangles", flush=True)

    t = time.perf_counter()
    out, _, _, rep = lod(mesh, scene.room, scene.windows, measure=False)
    t_lod = time.perf_counter() - t
    target = out.n_faces
    rows = []

    def measure(name, faces_or_mesh, seconds):
        m = faces_or_mesh if isinstance(faces_or_mesh, Mesh) else _compact(mesh.vertices, faces_or_mesh)
        h = hausdorff(mesh, m)
        rows.append({"method": name, "seconds": round(seconds, 3), "triangles": int(m.n_faces),
                     "hausdorff_m": float(max(h[0], h[1])), "mean_distance_m": float(max(h[2], h[3]))})
        print(json.dumps(rows[-1]), flush=True)

    # timings: the best of --repeat runs each (this machine is shared), alternating
    normals = vertex_normals(mesh.vertices, mesh.faces)
    opts = meshoptimizer.SIMPLIFY_LOCK_BORDER
    err = pixel_angle(scene.room, scene.windows) * 40.0
    weights = np.array([err / 0.05] * 3 + [err / 0.25] * 3, np.float32)

    def raw_run(with_attributes, count):
        # raw meshoptimizer as a user would call it: float32 positions (and attributes) made
        # from the float64 mesh, then one call on the whole mesh
        V32 = np.ascontiguousarray(mesh.vertices - mesh.vertices.mean(axis=0), np.float32)
        if not with_attributes:
            return simplify(mesh.faces, V32, 1.0, options=opts, target_triangles=count)[0]
        attrs = np.hstack([mesh.albedo, normals]).astype(np.float32)
        return simplify(mesh.faces, V32, 1.0, attrs, weights, options=opts, target_triangles=count)[0]

    times = {"pass": [], "raw": [], "raw_a": []}
    for _ in range(args.repeat):
        t = time.perf_counter()
        faces, *_ = simplify_bands(mesh, scene.room, scene.windows, 1.0, normals=normals)
        times["pass"].append(time.perf_counter() - t)
        t = time.perf_counter()
        raw = raw_run(False, len(faces))
        times["raw"].append(time.perf_counter() - t)
        t = time.perf_counter()
        raw_a = raw_run(True, len(faces))
        times["raw_a"].append(time.perf_counter() - t)
    t_pass, t_raw, t_raw_a = (min(times[k]) for k in ("pass", "raw", "raw_a"))
    measure("meshprep lod (one pass, 1 px, not enforced)", faces, t_pass)
    measure("meshprep lod (default: 1 px, Hausdorff enforced)", out, t_lod)
    measure("raw meshoptimizer simplify", raw, t_raw)
    measure("raw meshoptimizer simplify_with_attributes", raw_a, t_raw_a)

    import fast_simplification

    # the peers timed as meshprep's side is: the best of --repeat runs each
    times["fast_simplification"] = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        pts, fs = fast_simplification.simplify(mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32),
                                               target_reduction=1 - len(faces) / mesh.n_faces)
        times["fast_simplification"].append(time.perf_counter() - t)
    measure("fast-simplification", Mesh(pts, fs), min(times["fast_simplification"]))

    if not args.skip_pymeshlab:
        import pymeshlab

        times["pymeshlab"] = []
        for _ in range(args.repeat):
            ms = pymeshlab.MeshSet()
            ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
            t = time.perf_counter()
            ms.meshing_decimation_quadric_edge_collapse(targetfacenum=len(faces), preserveboundary=True)
            times["pymeshlab"].append(time.perf_counter() - t)
        m = ms.current_mesh()
        measure("pymeshlab quadric edge collapse", Mesh(m.vertex_matrix(), m.face_matrix()), min(times["pymeshlab"]))

    result = {"scene": targets, "input_triangles": int(mesh.n_faces), "lod_default_triangles": int(target),
              "one_pass_triangles": int(len(faces)), "rows": rows,
              "ratio_lod_pass_to_raw_with_attributes": round(t_pass / t_raw_a, 3),
              "ratio_lod_pass_to_raw_plain": round(t_pass / t_raw, 3), "timings_s": times,
              "bands": rep["bands"]}
    result["peak_memory_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"{'method':<50} {'s':>8} {'triangles':>10} {'Hausdorff m':>12}")
    for r in rows:
        print(f"{r['method']:<50} {r['seconds']:>8.2f} {r['triangles']:>10,} {r['hausdorff_m']:>12.4f}")
    print(f"lod pass / raw meshoptimizer with attributes: {result['ratio_lod_pass_to_raw_with_attributes']:.2f}x; "
          f"/ plain simplify: {result['ratio_lod_pass_to_raw_plain']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
