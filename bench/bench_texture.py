"""Textures: what they cost each stage, the albedo error lod and cull cause, GLSL against
the CPU reference — on the real textured scan (tests/data/textured_scan.toml: the Bali mask,
100k triangles, one 4096² JPEG atlas).

    python bench/bench_texture.py [--out bench_texture.json] [--picture docs/textured.png]
    python bench/bench_texture.py --synthetic medium    # synth --textures against synth

Runs ``meshprep run`` twice, each in its own process: on the textured scan, and on the same
mesh with its atlas dropped (the vertex albedo, the mean of each vertex's texels, kept);
reports every stage's seconds and peak memory side by side. Then, on the textured run's
output: the albedo error through the window (the full-resolution scan against cull's
output, both drawn as albedo at 1024x768 from the room's centre; targets: mean ≤ 2/255,
99th percentile ≤ 16/255 per channel) and the GLSL runtime against the CPU reference per
pixel. ``--picture`` writes grey albedo | per-vertex albedo | the atlas per fragment at 13:00.
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "tests" / "data" / "textured_scan.toml"


def meshprep_run(scene, out):
    subprocess.run([sys.executable, "-m", "meshprep", "-q", "run", str(scene), "-o", str(out), "--frames", "13:00",
                    "--frame-size", "1024x768", "--no-timelapse"], check=True)
    report = json.loads((out / "run_report.json").read_text())
    return {s["stage"]: {"seconds": s["report"]["seconds"], "peak_memory_mb": s["report"].get("peak_memory_mb"),
                         "triangles_out": s["report"].get("output_triangles")} for s in report["stages"]}


def untextured_scene(work):
    """The scan without its atlas (vertex albedo kept), and a scene naming it."""
    from meshprep.core.mesh import Mesh
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh, write_ply

    scene = load_scene(SCENE)
    mesh = load_mesh(scene.model.chunks[0])
    write_ply(work / "untextured.ply", Mesh(mesh.vertices, mesh.faces, mesh.albedo, "untextured"))
    text = SCENE.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("chunks"))
    (work / "untextured.toml").write_text(text.replace(line, 'chunks = "untextured.ply"'))
    return work / "untextured.toml"


def full_model(scene, run):
    """The full-resolution model the run started from: its chunks, the ground and the
    repaired filler (split's output), as the scene's files hold them."""
    from meshprep.core.mesh import concatenate
    from meshprep.formats.meshio import load_mesh

    parts = [load_mesh(p, units=scene.model.units) for p in scene.model.chunks]
    if scene.model.ground is not None:
        parts.append(load_mesh(scene.model.ground, units=scene.model.units))
    filler = run / "split" / "filler_split.ply"
    if scene.model.filler is not None and filler.is_file():
        parts.append(load_mesh(filler))
    return concatenate(parts, name="full model")


def albedo_error(scene, run):
    """The full-resolution model against cull's output, drawn as albedo (trilinear) through
    every window from the room's centre at 1024x768; over the pixels both cover."""
    from meshprep.formats.meshio import load_mesh
    from meshprep.runtime.raster import render_albedo

    full = full_model(scene, run)
    out = load_mesh(run / "cull" / "cull.ply")
    diffs, differs, pixels = [], 0, 0
    for w in scene.windows:
        a, ca = render_albedo(full, w, scene.room.center, (1024, 768))
        b, cb = render_albedo(out, w, scene.room.center, (1024, 768))
        both = ca & cb
        diffs.append(np.abs(a.astype(int) - b.astype(int))[both])
        differs += int((ca ^ cb).sum())
        pixels += int(both.sum())
    d = np.concatenate(diffs)
    return {"triangles_full": full.n_faces, "triangles_out": out.n_faces, "windows": len(scene.windows),
            "pixels": pixels, "coverage_differs_px": differs,
            "mean_per_channel": d.mean(axis=0).round(4).tolist(),
            "p99_per_channel": np.percentile(d, 99, axis=0).tolist(), "max": int(d.max()),
            "target": "mean <= 2/255, p99 <= 16/255 per channel",
            "met": bool(d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 16)}


def glsl_vs_cpu(scene, run, picture=None):
    from meshprep.runtime.evaluate import step_constants
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    pkg = BakedPackage.load(run / "bake")
    out = {}
    r = Renderer(pkg, (1024, 768), shadows="baked")  # the CPU reference's light is per vertex
    try:
        for hhmm in ("07:30", "13:00", "19:00"):
            c = step_constants(pkg.lapse["entries"][pkg.entry_at(hhmm)])
            gl = r.frame(scene.windows[0], scene.room.center, c).astype(int)
            cpu, cover = render_package(pkg, c, scene.windows[0], scene.room.center, (1024, 768))
            d = np.abs(gl - cpu.astype(int))[cover].max(axis=1)
            out[hhmm] = {"pixels": int(cover.sum()), "mean": round(float(np.abs(gl - cpu)[cover].mean()), 4),
                         "within_2": round(float((d <= 2).mean()), 6), "max": int(d.max())}
        if picture is not None:
            import imagecodecs

            c = step_constants(pkg.lapse["entries"][pkg.entry_at("13:00")])
            views = []
            for variant in ("grey", "vertex", "atlas"):
                if variant == "atlas":
                    views.append(r.frame(scene.windows[0], scene.room.center, c))
                    continue
                bufs = [dict(b, texture=None, albedo=np.full_like(b["albedo"], 0.5) if variant == "grey" else b["albedo"])
                        for b in pkg.buffers]
                rv = Renderer(BakedPackage(bufs, pkg.lapse, pkg.folder), (1024, 768), shadows="baked")
                views.append(rv.frame(scene.windows[0], scene.room.center, c))
                rv.release()
            gap = np.full((768, 8, 3), 255, np.uint8)
            image = np.concatenate([views[0], gap, views[1], gap, views[2]], axis=1)[::2, ::2]
            Path(picture).write_bytes(imagecodecs.png_encode(np.ascontiguousarray(image)))
    finally:
        r.release()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench_texture.json")
    ap.add_argument("--picture", default=None, help="write grey | per-vertex | atlas at 13:00 here (PNG)")
    ap.add_argument("--synthetic", default=None, metavar="SCALE",
                    help="the synthetic scene with atlases (synth --textures) at SCALE, against the untextured one")
    args = ap.parse_args(argv)
    from meshprep.formats.manifest import load_scene

    work = Path(tempfile.mkdtemp(prefix="meshprep-bench-texture-"))
    if args.synthetic:
        for name, extra in (("textured", ["--textures"]), ("untextured", [])):
            subprocess.run([sys.executable, "-m", "meshprep", "-q", "synth", str(work / f"{name}_scene"), "--scale",
                            args.synthetic, *extra], check=True)
        scene_path, plain_path = work / "textured_scene" / "scene.toml", work / "untextured_scene" / "scene.toml"
    else:
        scene_path = SCENE
    scene = load_scene(scene_path)
    if not Path(scene.model.chunks[0]).is_file():
        sys.exit(f"{scene.model.chunks[0]}: the textured scan is not here (../shared/data ships beside the project)")
    textured = meshprep_run(scene_path, work / "textured")
    plain = meshprep_run(plain_path if args.synthetic else untextured_scene(work), work / "untextured")
    stages = {k: {"textured": textured[k], "untextured": plain.get(k),
                  "time_ratio": round(textured[k]["seconds"] / max(plain[k]["seconds"], 1e-3), 3) if k in plain else None}
              for k in textured}
    result = {"scene": str(scene_path), "stages": stages, "albedo_error": albedo_error(scene, work / "textured"),
              "glsl_vs_cpu": glsl_vs_cpu(scene, work / "textured", args.picture)}
    from resource import RUSAGE_SELF, getrusage

    result["peak_memory_mb"] = round(getrusage(RUSAGE_SELF).ru_maxrss / 1024, 1)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"{'stage':10s} {'textured s':>11s} {'plain s':>9s} {'ratio':>6s} {'textured MB':>12s} {'plain MB':>9s}")
    for k, v in stages.items():
        p = v["untextured"] or {}
        print(f"{k:10s} {v['textured']['seconds']:11.2f} {p.get('seconds', float('nan')):9.2f} "
              f"{v['time_ratio'] or float('nan'):6.2f} {v['textured']['peak_memory_mb'] or 0:12.1f} "
              f"{p.get('peak_memory_mb') or 0:9.1f}")
    e = result["albedo_error"]
    print(f"albedo error through the window: mean {e['mean_per_channel']} p99 {e['p99_per_channel']} max {e['max']} "
          f"({e['triangles_full']:,} -> {e['triangles_out']:,} triangles; {'met' if e['met'] else 'MISSED'})")
    for hhmm, g in result["glsl_vs_cpu"].items():
        print(f"GLSL vs CPU at {hhmm}: mean {g['mean']:.3f}/255, {100 * g['within_2']:.3f} % within 2/255, "
              f"max {g['max']}/255")


if __name__ == "__main__":
    main()
