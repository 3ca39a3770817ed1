"""Synthetic scene generation per scale: time, peak memory, triangle counts against targets.

    python bench/bench_synth.py --scale medium [--out DIR]

Targets (issue): small <= 20 s, medium <= 3 min; counts within ±20 % of the scale's target.
"""

import argparse
import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

from meshprep.pipelines.command import synth
from meshprep.synthetic.scales import SCALES

LIMITS_S = {"small": 20.0, "medium": 180.0, "large": None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", choices=list(SCALES), default="medium")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="keep the scene here (default: a temporary folder)")
    args = ap.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) / args.scale
    t0 = time.perf_counter()
    report = synth(out, args.scale, args.seed, force=True)
    wall = time.perf_counter() - t0
    target = SCALES[args.scale].temple_triangles
    result = {
        "scale": args.scale, "seconds": round(wall, 2), "limit_s": LIMITS_S[args.scale],
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "temple_triangles": report["temple_triangles"], "target": target,
        "ratio_to_target": round(report["temple_triangles"] / target, 4),
        "ground_triangles": report["ground_triangles"], "chunks": report["chunks"],
        "sky_images": report["sky_images"],
        "disk_mb": round(sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 2**20, 1),
    }
    ok = 0.8 <= result["ratio_to_target"] <= 1.2 and (LIMITS_S[args.scale] is None or wall <= LIMITS_S[args.scale])
    result["within_targets"] = ok
    print(json.dumps(result, indent=2))
    if not args.out:
        shutil.rmtree(out.parent, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
