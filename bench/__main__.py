"""The benchmark suite: every stage next to its raw kernel or peer, in one run.

    python -m bench [--scene DIR] [--out bench_suite.json] [--skip lod,cull,...] [--mitsuba]

On the medium synthetic scene (synthesised once, or ``--scene``), each benchmark runs in its
own process (so its peak memory is its own): synth, lod (against raw meshoptimizer,
fast-simplification, pymeshlab), cull (against raw embreex on the same rays, with the
1000-view validation), bake (shadow rays against raw embreex; transfer bounces against the
first pass), runtime (the evaluator against the memory-traffic bound; the renderer on the
small scene's package), and with ``--mitsuba`` the path-traced check of the baked shading.
Prints one table — stage, meshprep's time, the kernel's or peer's time on the same work,
the ratio, the measured error, peak memory — and writes it with every benchmark's own JSON.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def run(script, args, out):
    """Run ``bench/<script>`` in a child process; returns (its JSON, seconds, its peak MB)."""
    t = time.perf_counter()
    cmd = [sys.executable, str(HERE / script), *map(str, args), "--out", str(out)]
    print(f"$ {' '.join(cmd)}", flush=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE), os.environ.get("PYTHONPATH", "")]))
    subprocess.run(cmd, check=True, env=env)
    seconds = time.perf_counter() - t
    result = json.loads(Path(out).read_text())
    return result, seconds, result.get("peak_memory_mb")  # each benchmark measures its own peak


def machine():
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "system": platform.platform()}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="a medium synthetic scene folder (default: synthesise one)")
    ap.add_argument("--mesh", default=None, help="lod's output for the scene (cull's input; default: cull runs lod)")
    ap.add_argument("--out", default="bench_suite.json")
    ap.add_argument("--skip", default="", help="comma-separated: synth, lod, cull, bake, runtime")
    ap.add_argument("--mitsuba", action="store_true", help="also the path-traced check (pip install -e .[bench])")
    args = ap.parse_args(argv)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    work = Path(tempfile.mkdtemp(prefix="meshprep-bench-"))
    rows, results = [], {"machine": machine()}

    scene = Path(args.scene) if args.scene else None
    if scene is None or "synth" not in skip:
        target = scene or work / "medium"
        if scene is None:
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "meshprep", "synth", str(target), "--scale", "medium",
                            "--report", str(work / "synth.json")], check=True)
            r = json.loads((work / "synth.json").read_text())
            scene = target
            results["synth"] = r
            rows.append(["synth (medium)", time.perf_counter() - t, None, None, None,
                         f"{r.get('temple_triangles', 0):,} scan triangles, {r.get('sky_images', 0)} probes", None])
    if "lod" not in skip:
        r, s, peak = run("bench_lod.py", ["--scene", scene], work / "lod.json")
        results["lod"] = r
        by = {row["method"]: row for row in r["rows"]}
        ours = by["meshprep lod (one pass, 1 px, not enforced)"]
        raw = by["raw meshoptimizer simplify_with_attributes"]
        rows.append(["lod one pass vs raw meshoptimizer (attributes)", ours["seconds"], "meshoptimizer",
                     raw["seconds"], ours["seconds"] / raw["seconds"],
                     f"Hausdorff {ours['hausdorff_m']:.3f} m (raw {raw['hausdorff_m']:.3f})", peak])
        for name, peer in (("pymeshlab", "pymeshlab quadric edge collapse"), ("fast-simplification", "fast-simplification")):
            if peer in by:
                rows.append([f"lod one pass vs {name}", ours["seconds"], name, by[peer]["seconds"],
                             ours["seconds"] / by[peer]["seconds"], f"Hausdorff {by[peer]['hausdorff_m']:.3f} m (peer)",
                             None])
    if "cull" not in skip:
        extra = ["--mesh", args.mesh] if args.mesh else []
        r, s, peak = run("bench_cull.py", ["--scene", scene, *extra], work / "cull.json")
        results["cull"] = r
        t = r["throughput"]
        v = r["validation"]
        rows.append(["cull sampling vs raw embreex (same rays)", t["sampling_seconds"], "embreex",
                     t["raw_embreex_seconds"], t["sampling_seconds"] / t["raw_embreex_seconds"],
                     f"{100 * r['cull']['removed_fraction']:.1f} % removed; missing px mean {v['mean_missing_px']:.2f} "
                     f"max {v['max_missing_px']:.0f} ({v['views']} views)", peak])
    if "bake" not in skip:
        r, s, peak = run("bench_bake.py", ["--scene", scene], work / "bake.json")
        results["bake"] = r
        sh, tr = r["shadow"], r["transfer"]
        rows.append(["bake shadow rays vs raw embreex (same rays)", sh["meshprep_seconds"], "embreex",
                     sh["raw_threads_seconds"], sh["meshprep_seconds"] / sh["raw_threads_seconds"],
                     f"{sh['rays']:,} rays; {sh['bits_differing']:,} of {sh['bits_compared']:,} bits differ", peak])
        rows.append(["bake transfer: 4 bounces vs first pass", tr["bounces_seconds"], "first pass",
                     tr["first_pass_seconds"], tr["bounces_seconds"] / tr["first_pass_seconds"],
                     f"bounce change {tr['bounce_change'][-1]:.4f} at the 4th", None])
    if "runtime" not in skip:
        small = work / "small"
        subprocess.run([sys.executable, "-m", "meshprep", "synth", str(small), "--scale", "small"], check=True)
        subprocess.run([sys.executable, "-m", "meshprep", "run", str(small / "scene.toml"), "-o", str(work / "run"),
                        "--no-timelapse"], check=True)
        r, s, peak = run("bench_runtime.py", ["--package", work / "run" / "bake", "--scene", small / "scene.toml"],
                         work / "runtime.json")
        results["runtime"] = r
        rows.append(["evaluator, 700k vertices vs memory-traffic bound", r["evaluate_ms_best"] / 1e3, "stream copy",
                     r["memory_traffic_bound_ms"] / 1e3, r["ratio_to_bound"],
                     f"max difference to float64 {r['max_abs_difference']:.1e}", peak])
        g = r.get("renderer")
        if g:
            rows.append([f"renderer, {g['resolution'][0]}x{g['resolution'][1]}, {g['package_triangles']:,} triangles",
                         1 / g["frames_per_second_one_window"], None, None, None,
                         f"{g['frames_per_second_one_window']:.1f} frames/s one window ({g['gl_renderer']}); "
                         f"GLSL vs numpy {g['glsl_vs_numpy_max']:.1e}", None])
    if args.mitsuba:
        t = time.perf_counter()
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE)]))
        subprocess.run([sys.executable, str(HERE / "validate_bake.py"), "--scene", str(scene), "--out",
                        str(work / "mitsuba")], check=True, env=env)
        r = json.loads((work / "mitsuba" / "validate_bake.json").read_text())
        results["mitsuba"] = r
        rows.append(["baked shading vs Mitsuba 3 path tracer", time.perf_counter() - t, "mitsuba", None, None,
                     f"relative RMSE {r['relative_rmse_vs_model_reference']:.3f} (sunlit pixels "
                     f"{r['relative_rmse_sunlit_pixels']:.3f})", None])

    results["table"] = [dict(zip(("work", "meshprep_s", "against", "against_s", "ratio", "measured", "peak_mb"), row))
                        for row in rows]
    Path(args.out).write_text(json.dumps(results, indent=2, default=str) + "\n")
    m = results["machine"]
    print(f"\nmeshprep benchmark suite on {m['cpu']} ({m['cores']} cores), Python {m['python']}\n")
    print("ratio = meshprep's time / theirs on the same work (below 1: meshprep is faster)\n")
    print("| work | meshprep [s] | against | their [s] | ratio | measured | peak MB |")
    print("|---|---|---|---|---|---|---|")
    for w, ours, against, theirs, ratio, measured, peak in rows:
        print(f"| {w} | {ours:.3f} | {against or ''} | {'' if theirs is None else f'{theirs:.3f}'} | "
              f"{'' if ratio is None else f'{ratio:.2f}'} | {measured} | {'' if peak is None else f'{peak:.0f}'} |")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
