"""The pipeline on a Dask cluster against one process: wall times, peak memory, the same files.

    python bench/bench_cluster.py --scene DIR [--workers 2] [--threads 2] [--out bench_cluster.json]

Runs ``meshprep run`` twice on the scene, each in its own process: once with ``--threads``
threads, once with ``--scheduler local:N`` (N worker processes of one thread each, started
by the run); then compares every output file byte for byte (reports aside) and prints each
stage's seconds side by side, the ratio (cluster / threads; the goal: within 1.15), the
client's peak resident memory, the workers' largest peak (from the stages' reports) and the
cluster's tasks and bytes per stage.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: runs a command and prints the largest peak resident memory [kB] of it and its descendants
_WRAP = ("import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True); "
         "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")


def meshprep_run(scene, out, extra):
    """``meshprep run`` in a child process; returns (wall seconds, the largest peak resident
    memory of the run's processes [MB] — the client's or a worker's —, the run's report)."""
    t = time.perf_counter()
    cmd = [sys.executable, "-m", "meshprep", "-q", "run", str(scene), "-o", str(out), "--no-timelapse", *extra]
    print("$", " ".join(cmd), flush=True)
    r = subprocess.run([sys.executable, "-c", _WRAP, *cmd], check=True, stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    report = json.loads((out / "run_report.json").read_text())
    return wall, int(r.stdout.split()[-1]) / 1024, report


def outputs(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and (p.suffix != ".json" or p.name == "lapse.json")
            and p.name not in ("report.md", ".meshprep-hashes.json")}


def cluster_figures(report):
    """Per stage: the cluster's figures from its report (the keys the stages use)."""
    out = {}
    for s in report["stages"]:
        r = s["report"]
        for key in ("probe_cluster", "cluster", "shadow_cluster", "transfer_cluster"):
            if key in r:
                out[f"{s['stage']}.{key}"] = r[key]
        if "cluster" in r.get("sampling", {}):
            out[f"{s['stage']}.sampling"] = r["sampling"]["cluster"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", type=Path, required=True, help="a scene folder (meshprep synth's) or its scene.toml")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("bench_cluster.json"))
    args = ap.parse_args(argv)
    scene = args.scene / "scene.toml" if args.scene.is_dir() else args.scene
    with tempfile.TemporaryDirectory(prefix="meshprep-bench-cluster-") as work:
        work = Path(work)
        t_wall, t_peak, t_rep = meshprep_run(scene, work / "threads", ["--threads", str(args.threads)])
        c_wall, c_peak, c_rep = meshprep_run(scene, work / "cluster", ["--scheduler", f"local:{args.workers}"])
        a, b = outputs(work / "threads"), outputs(work / "cluster")
        differ = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    stages = []
    c_by = {s["stage"]: s for s in c_rep["stages"]}
    for s in t_rep["stages"]:
        c = c_by[s["stage"]]
        stages.append({"stage": s["stage"], "threads_s": s["seconds"], "cluster_s": c["seconds"],
                       "ratio": round(c["seconds"] / s["seconds"], 3) if s["seconds"] else None,
                       "threads_peak_mb": s["report"].get("peak_memory_mb"),
                       "client_peak_mb": c["report"].get("peak_memory_mb")})
    figures = cluster_figures(c_rep)
    worker_peak = max((f.get("worker_peak_memory_mb") or 0 for f in figures.values()), default=None)
    result = {"scene": str(scene), "threads": args.threads, "workers": args.workers,
              "threads_wall_s": round(t_wall, 2), "cluster_wall_s": round(c_wall, 2),
              "ratio": round(c_wall / t_wall, 3), "same_files": not differ, "differing_files": differ,
              "files_compared": len(a), "worker_peak_memory_mb": worker_peak,
              "largest_process_peak_mb": {"threads": round(t_peak), "cluster": round(c_peak)}, "stages": stages,
              "cluster": figures}
    print(f"\n{'stage':<10}{'threads s':>11}{'cluster s':>11}{'ratio':>8}{'peak MB':>10}{'client MB':>11}")
    for s in stages:
        print(f"{s['stage']:<10}{s['threads_s']:>11.1f}{s['cluster_s']:>11.1f}{s['ratio'] or 0:>8.2f}"
              f"{s['threads_peak_mb'] or 0:>10.0f}{s['client_peak_mb'] or 0:>11.0f}")
    print(f"{'run':<10}{t_wall:>11.1f}{c_wall:>11.1f}{c_wall / t_wall:>8.2f}   (wall, process start included)")
    print(f"largest process peak: threads {t_peak:.0f} MB, cluster {c_peak:.0f} MB; workers' largest peak: "
          f"{worker_peak} MB; files compared: {len(a)}, differing: {differ or 'none'}")
    for k, f in figures.items():
        print(f"  {k}: {f['tasks']} tasks, sent {f['bytes_sent'] / 1e6:.1f} MB, received "
              f"{f['bytes_received'] / 1e6:.1f} MB, scattered {f['bytes_scattered'] / 1e6:.1f} MB, task median "
              f"{f['task_seconds_median']} s max {f['task_seconds_max']} s, outside {f['seconds_outside_tasks']} s")
    args.out.write_text(json.dumps(result, indent=1))
    return 0 if not differ else 1


if __name__ == "__main__":
    sys.exit(main())
