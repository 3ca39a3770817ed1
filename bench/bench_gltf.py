"""The size of meshprep's GLB files with and without ``--compress`` (EXT_meshopt_compression)
and the time to encode and decode, on a baked package.

    python bench/bench_gltf.py PACKAGE_FOLDER [--repeat 3]

The compressed file's bake attributes and albedo are checked to decode bit for bit to the
plain file's; its quantised positions and normals give their largest error (KHR_mesh_quantization
where within 1 mm and 0.4°).
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("package", help="a folder `meshprep bake` wrote")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from meshprep.formats.gltf import read_glb, write_glb

    meshes = read_glb(Path(args.package) / "baked.glb")
    out = {"buffers": len(meshes), "vertices": int(sum(len(m["attributes"]["POSITION"]) for m in meshes))}
    reads = {}
    with tempfile.TemporaryDirectory() as d:
        for name, compress in (("plain", False), ("meshopt", True)):
            path = Path(d) / f"{name}.glb"
            best_w = best_r = None
            for _ in range(args.repeat):
                t = time.perf_counter()
                write_glb(path, meshes, compress=compress)
                w = time.perf_counter() - t
                t = time.perf_counter()
                back = read_glb(path)
                r = time.perf_counter() - t
                best_w = w if best_w is None else min(best_w, w)
                best_r = r if best_r is None else min(best_r, r)
            reads[name] = back
            out[name] = {"bytes": path.stat().st_size, "write_seconds": round(best_w, 4),
                         "read_seconds": round(best_r, 4)}
    pairs = list(zip(reads["plain"], reads["meshopt"]))
    out["meshopt"]["bake_and_albedo_bit_for_bit"] = bool(all(
        np.array_equal(p["attributes"][k], c["attributes"][k])
        for p, c in pairs for k in p["attributes"] if k not in ("POSITION", "NORMAL")))
    out["meshopt"]["position_max_error_m"] = float(max(np.abs(p["attributes"]["POSITION"] - c["attributes"]["POSITION"]).max()
                                                       for p, c in pairs))
    cos = [np.einsum("ij,ij->i", p["attributes"]["NORMAL"].astype(np.float64),
                     c["attributes"]["NORMAL"] / np.linalg.norm(c["attributes"]["NORMAL"], axis=1, keepdims=True))
           for p, c in pairs]
    out["meshopt"]["normal_max_error_deg"] = float(max(np.degrees(np.arccos(np.clip(x, -1, 1))).max() for x in cos))
    out["ratio"] = round(out["meshopt"]["bytes"] / out["plain"]["bytes"], 4)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
