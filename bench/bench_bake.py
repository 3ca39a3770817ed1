"""bake's ray work against raw embreex on the same rays, on the medium synthetic scene.

    python bench/bench_bake.py [--scene DIR] [--runtime MESH] [--rays 256] [--out bench_bake.json]

- Shadow rays: meshprep's ``shadow_bits`` (92 steps, both cores) for every vertex of the
  welded scan against the full-resolution occluders (scan, ground, filler), next to raw
  embreex ``run(..., 'OCCLUDED')`` on exactly the same origins and directions, prepared
  beforehand, on the same two threads. Throughput ratio asked for: >= 0.90.
- SH transfer: ``sh_transfer`` on the runtime mesh (default: lod's one pass of the scan at
  1 px, about 200k triangles): first pass (rays and the cached-hit matrix) and the four
  bounces, timed apart. Asked for: bounces <= 20 % of the first pass.
"""

import argparse
import json
import resource
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from _common import scene_folder


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None)
    ap.add_argument("--runtime", default=None)
    ap.add_argument("--rays", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3, help="shadow timing runs (the best of each side is kept)")
    ap.add_argument("--out", default="bench_bake.json")
    args = ap.parse_args(argv)

    from meshprep.bake.shadows import shadow_bits
    from meshprep.bake.transfer import sh_transfer
    from meshprep.core.mesh import weld
    from meshprep.core.normals import vertex_normals
    from meshprep.core.rays import CHUNK, EmbreeRays
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh
    from meshprep.lod.bands import _compact, simplify_bands
    from meshprep.pipelines.artefacts import load_scene_meshes
    from meshprep.pipelines.command import run_files

    folder = scene_folder(args.scene, "medium")
    scene = load_scene(folder / "scene.toml")
    chunks, ground, filler = load_scene_meshes(scene)
    scan, _ = weld(chunks)
    lapse_path = Path(tempfile.mkdtemp()) / "lapse.json"
    run_files("sky", {"scene": folder / "scene.toml"}, {"lapse": lapse_path})
    lapse = json.loads(lapse_path.read_text())
    steps = np.array([e["sun_direction_enu"] for e in lapse["entries"][::lapse["sky_per_step"]]])
    rays = EmbreeRays([chunks, ground, filler])
    N = vertex_normals(scan.vertices, scan.faces)
    rays.occluded(scan.vertices[:1000] + 0.01, np.tile(steps[40], (1000, 1)))  # build the BVH first

    t = time.perf_counter()
    bits, rep = shadow_bits(scan.vertices, N, steps, rays)
    t_ours = time.perf_counter() - t

    # the same rays, prepared up front, through raw embreex on two threads
    offset = rep["ray_offset_m"]
    O, D, segments = [], [], []
    for j, l in enumerate(steps):
        if l[2] <= 0:
            continue
        idx = np.flatnonzero(N @ l > 0)
        O.append(scan.vertices[idx] + offset * N[idx])
        D.append(np.broadcast_to(l, (len(idx), 3)))
        segments.append((j, idx))
    O = np.ascontiguousarray(np.concatenate(O) - rays.origin, np.float32)
    D = np.ascontiguousarray(np.concatenate(D), np.float32)
    batches = [slice(s, min(s + CHUNK, len(O))) for s in range(0, len(O), CHUNK)]
    t = time.perf_counter()
    with ThreadPoolExecutor(rays.threads) as pool:
        raw = list(pool.map(lambda sl: rays.scene.run(O[sl], D[sl], query="OCCLUDED"), batches))
    t_raw = time.perf_counter() - t
    # best of --repeat for both sides, interleaved (this machine's timings drift)
    for _ in range(args.repeat - 1):
        t = time.perf_counter()
        shadow_bits(scan.vertices, N, steps, rays)
        t_ours = min(t_ours, time.perf_counter() - t)
        t = time.perf_counter()
        with ThreadPoolExecutor(rays.threads) as pool:
            list(pool.map(lambda sl: rays.scene.run(O[sl], D[sl], query="OCCLUDED"), batches))
        t_raw = min(t_raw, time.perf_counter() - t)
    t = time.perf_counter()
    for sl in batches:
        rays.scene.run(O[sl], D[sl], query="OCCLUDED")
    t_raw1 = time.perf_counter() - t
    n = len(O)
    # raw's answer as bits, bit by bit against meshprep's: lit where the ray is free; never
    # lit where the vertex faces away or the sun is down
    free = np.concatenate([r == -1 for r in raw])
    expected = np.zeros_like(bits)
    start = 0
    for j, idx in segments:
        expected[idx, j] = free[start:start + len(idx)]
        start += len(idx)
    differ = int((expected != bits).sum())
    shadow = {"rays": int(n), "threads": rays.threads, "meshprep_seconds": round(t_ours, 3),
              "raw_threads_seconds": round(t_raw, 3),
              "raw_one_thread_seconds": round(t_raw1, 3), "meshprep_rays_per_s": round(n / t_ours),
              "raw_rays_per_s": round(n / t_raw), "throughput_ratio": round(t_raw / t_ours, 3),
              "skipped_facing_away": rep["skipped_facing_away"], "skipped_sun_down": rep["skipped_sun_down"],
              "bits_compared": int(bits.size), "bits_differing": differ, "same_bits": differ == 0}
    print(json.dumps({"shadow": shadow}, indent=1), flush=True)

    if args.runtime:
        runtime = load_mesh(args.runtime)
    else:
        faces, *_ = simplify_bands(scan, scene.room, scene.windows, 1.0, normals=N)
        runtime = _compact(scan.vertices, faces)
        runtime.albedo = scan.albedo[np.unique(faces)]
    Nr = vertex_normals(runtime.vertices, runtime.faces)
    T, trep = sh_transfer(runtime.vertices, Nr, runtime.faces, runtime.albedo, EmbreeRays([runtime]), 1, args.rays, 4)
    first = trep["transfer_first_pass_seconds"]
    transfer = {"vertices": int(runtime.n_verts), "triangles": int(runtime.n_faces), "rays": trep["transfer_rays"],
                "first_pass_seconds": first, "bounces_seconds": round(trep["transfer_seconds"] - first, 3),
                "bounces_share_of_first_pass": round((trep["transfer_seconds"] - first) / first, 4),
                "bounce_change": trep["bounce_change"], "matrix_nonzeros": trep["bounce_matrix_nonzeros"]}
    print(json.dumps({"transfer": transfer}, indent=1), flush=True)
    peak = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    Path(args.out).write_text(json.dumps({"shadow": shadow, "transfer": transfer, "peak_memory_mb": peak}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
