"""The runtime's speed: the per-vertex evaluator against the memory-traffic bound, and the
renderer's frames per second.

    python bench/bench_runtime.py [--vertices 700000] [--package BAKED_DIR --scene SCENE.toml]
                                  [--out bench_runtime.json]

1. The compiled evaluator (meshprep.runtime.evaluate.evaluate, both cores) on ``--vertices``
   vertices for one time position, best and median of 50; next to the numpy reference and
   to the memory-traffic bound: the time to stream the same bytes (read albedo, normal,
   shadow words, transfer; write colours) with a plain numpy copy of that size.
2. With ``--package`` (a folder `meshprep bake` wrote) and its ``--scene``: the OpenGL
   renderer's frames per second at each window's resolution (one window, then all side by
   side, with the sky dome), with the sun's shadow from the bake's bits (the seed's) and from
   the sun's map per pixel (drawn again every frame: every entry's sun differs), side by side,
   and the largest difference between the vertex shader's output and the numpy evaluator at
   the vertices.
"""

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np


def best_median(fn, n):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vertices", type=int, default=700_000)
    ap.add_argument("--package", default=None, help="a baked package folder (for the renderer)")
    ap.add_argument("--scene", default=None, help="its scene.toml")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--out", default="bench_runtime.json")
    args = ap.parse_args(argv)

    from meshprep.bake.shadows import pack_float23
    from meshprep.runtime.evaluate import evaluate, evaluate_reference, step_constants

    rng = np.random.default_rng(0)
    n = args.vertices
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    A = {"albedo": rng.uniform(0.05, 0.9, (n, 3)).astype(np.float32), "normal": normals.astype(np.float32),
         "mask": pack_float23(rng.random((n, 92)) < 0.5), "transfer": rng.uniform(0, 1, (n, 4)).astype(np.float32)}
    entry = {"shadow_step": 50, "sun_direction_enu": [0.3, -0.5, 0.81], "sun_irradiance_rgb": [60.0, 55.0, 48.0],
             "sky_sh_rgb": [[9.0, 10.0, 12.0], [0.5, 0.6, 0.9], [2.0, 2.2, 3.0], [0.4, 0.5, 0.8]],
             "exposure_stops": -5.0}
    c = step_constants(entry)
    out = evaluate(A["albedo"], A["normal"], A["mask"], A["transfer"], c)  # compile / load
    fast = best_median(lambda: evaluate(A["albedo"], A["normal"], A["mask"], A["transfer"], c, out), 50)
    ref = best_median(lambda: evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c), 3)
    err = float(np.abs(out - evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c)).max())
    nbytes = sum(a.nbytes for a in A.values()) + out.nbytes
    src = np.ones(nbytes // 4, np.float32)
    dst = np.empty_like(src)
    copy = best_median(lambda: np.copyto(dst, src), 20)  # reads and writes nbytes: twice the traffic
    stream_s = copy[0] / 2
    result = {"vertices": n, "bytes_per_vertex": nbytes / n,
              "evaluate_ms_best": round(1e3 * fast[0], 3), "evaluate_ms_median": round(1e3 * fast[1], 3),
              "reference_numpy_ms": round(1e3 * ref[0], 1), "max_abs_difference": err,
              "memory_traffic_bound_ms": round(1e3 * stream_s, 3), "ratio_to_bound": round(fast[0] / stream_s, 2)}
    print(f"evaluator: {n:,} vertices, {nbytes / n:.0f} B each: {1e3 * fast[0]:.2f} ms best, {1e3 * fast[1]:.2f} ms "
          f"median (numpy reference {1e3 * ref[0]:.0f} ms; max difference {err:.1e}); streaming the same bytes "
          f"{1e3 * stream_s:.2f} ms -> {fast[0] / stream_s:.2f}x the memory-traffic bound", flush=True)

    if args.package:
        from meshprep.formats.manifest import load_scene
        from meshprep.pipelines.render import SkyImages, compose
        from meshprep.runtime.renderer import BakedPackage, Renderer

        pkg = BakedPackage.load(args.package)
        scene = load_scene(args.scene)
        w0 = scene.windows[0]
        entries = pkg.lapse["entries"]
        skies = SkyImages(scene)
        P = pkg.concatenated()
        frames = [entries[k] for k in np.linspace(0, len(entries) - 1, args.frames).astype(int)]
        sky0 = skies(frames[0])
        modes = {}
        for mode in ("baked", "map"):  # the seed's bits per vertex; the sun's map per pixel (drawn each frame)
            r = Renderer(pkg, tuple(w0.pixels), shadows=mode)
            try:
                diffs = []
                for e in entries[:: max(1, len(entries) // 8)]:
                    ce = step_constants(e)
                    gl = r.vertex_colours(ce)
                    diffs.append(float(np.abs(gl - evaluate_reference(P["albedo"], P["normal"], P["mask"],
                                                                       P["transfer"], ce)).max()))
                r.frame(w0, scene.room.center, step_constants(frames[0]), sky0)  # warm up
                t = time.perf_counter()
                for e in frames:
                    r.frame(w0, scene.room.center, step_constants(e), sky0)
                one = args.frames / (time.perf_counter() - t)
                t = time.perf_counter()
                for e in frames:
                    compose(r, scene.windows, scene.room.center, step_constants(e), sky0)
                every = args.frames / (time.perf_counter() - t)
                info = r.ctx.info.get("GL_RENDERER", "")
            finally:
                r.release()
            modes[mode] = {"frames_per_second_one_window": round(one, 2),
                           "frames_per_second_all_windows": round(every, 2),
                           "glsl_vs_numpy_max": max(diffs)}
            print(f"renderer ({info}), shadows {mode}: {pkg.triangles:,} triangles at {w0.pixels[0]}x{w0.pixels[1]} "
                  f"with the sky dome: {one:.1f} frames/s one window, {every:.1f} frames/s all {len(scene.windows)}; "
                  f"GLSL vs numpy at the vertices max {max(diffs):.1e}")
        result["renderer"] = {"package_vertices": pkg.vertices, "package_triangles": pkg.triangles,
                              "gl_renderer": info, "resolution": list(w0.pixels), "windows": len(scene.windows),
                              **modes["map"], "shadows": modes,
                              "map_over_baked_frame_time": round(modes["baked"]["frames_per_second_one_window"]
                                                                 / modes["map"]["frames_per_second_one_window"], 2)}
    result["peak_memory_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
