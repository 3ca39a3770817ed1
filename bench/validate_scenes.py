"""`validate_bake.py` on three scenes in one run, every lighting option's figures side by side.

    python bench/validate_scenes.py [--small DIR] [--medium DIR] [--scan MESH] [--spp 256]
        [--rays 256] [--medium-rays 64] [--order 1] [--out DIR]

The scenes: the small synthetic temple, the medium one (synthesised when not given; the
welded 2.5M-triangle model, so its transfer rays default to 64: the bounce matrix of 256 a
vertex would not fit in this machine's memory), and one that is not the temple — a real scan
(default: the ISTI-CNR gargoyle from ../shared/data, whose file has y up: ``--scan-up``) stood
30 m high on the small scene's ground, under its sky. Each scene's full figures are in OUT/<scene>/validate_bake.json (and its
picture beside them); the table, in OUT/validate_scenes.json and on standard output, gives for
every option the relative RMSE over every model pixel against the model reference, over the
sunlit pixels, and against full path tracing, each with the reference's own noise (two seeds)
taken off in quadrature where the bench measured it.
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import validate_bake  # noqa: E402
from _common import scene_folder  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GARGOYLE = ROOT.parent / "shared" / "data" / "meshes" / "gargo.ply"
FIGURES = (("relative_rmse_vs_model_reference", "every pixel"), ("relative_rmse_sunlit_pixels", "sunlit"),
           ("relative_rmse_vs_full_path_tracing", "vs full PT"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--small", default=None, help="the small synthetic scene's folder (default: synthesise it)")
    ap.add_argument("--medium", default=None, help="the medium synthetic scene's folder (default: synthesise it)")
    ap.add_argument("--scan", default=str(GARGOYLE), help="the real scan of the third scene")
    ap.add_argument("--scan-up", default="y", choices=("x", "y", "z"),
                    help="the scan's axis that points up (the gargoyle's file: y)")
    ap.add_argument("--scan-height", type=float, default=30.0,
                    help="the scan's height [m] (30: as much of the view as the temple's front)")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--rays", type=int, default=256, help="transfer rays a vertex on small and the scan")
    ap.add_argument("--medium-rays", type=int, default=64, help="transfer rays a vertex on medium")
    ap.add_argument("--order", type=int, default=1, choices=(1, 2), help="the SH order of the sky and the transfer")
    ap.add_argument("--out", default="validate_scenes")
    args = ap.parse_args(argv)
    if not Path(args.scan).is_file():
        sys.exit(f"{args.scan}: no such scan (the shared test data is not in this clone: give --scan MESH)")
    out = Path(args.out)
    small = scene_folder(args.small, "small")
    runs = {"small": ["--scene", str(small), "--rays", str(args.rays)],
            "medium": ["--scene", str(scene_folder(args.medium, "medium")), "--rays", str(args.medium_rays)],
            "scan": ["--scene", str(small), "--scan", args.scan, "--scan-up", args.scan_up,
                     "--scan-height", str(args.scan_height), "--rays", str(args.rays)]}
    results = {}
    for name, extra in runs.items():
        print(f"== {name}", flush=True)
        validate_bake.main([*extra, "--spp", str(args.spp), "--order", str(args.order), "--out", str(out / name)])
        results[name] = json.loads((out / name / "validate_bake.json").read_text())
    table = []
    for name, r in results.items():
        for option, figures in r["options"].items():  # "seed": the bits per vertex, the seed's equation
            row = {"scene": name, "option": option}
            for key, _ in FIGURES:
                row[key] = figures[key]
                if key + "_less_noise" in figures:
                    row[key + "_less_noise"] = figures[key + "_less_noise"]
            table.append(row)
    scenes = {k: {"triangles": r["triangles"], "scan": r.get("scan"), "entry": r["entry"],
                  "transfer_rays": r["transfer_rays"], "error_split": r["error_split"],
                  "reference_noise": r.get("reference_noise"), "transfer_noise": r["transfer_noise"]}
              for k, r in results.items()}
    summary = {"sh_order": args.order, "spp": args.spp, "scenes": scenes, "table": table}
    (out / "validate_scenes.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"{'option':32s}" + "".join(f"{name + ' ' + label:>22s}" for name in results for _, label in FIGURES))
    for option in [row["option"] for row in table if row["scene"] == "small"]:
        cells = []
        for name in results:
            row = next(r for r in table if r["scene"] == name and r["option"] == option)
            cells += [f"{100 * row[key]:21.2f}%" for key, _ in FIGURES]
        print(f"{option:32s}" + "".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
