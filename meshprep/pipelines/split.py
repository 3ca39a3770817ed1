"""``meshprep split``: repair a CAD filler mesh against the scan."""

import time
from pathlib import Path

from meshprep.errors import InputError
from meshprep.mesh import concatenate
from meshprep.meshio import load_mesh, write_obj, write_ply
from meshprep.split import scan_resolution, split_filler


def write_mesh(path, mesh):
    """PLY or OBJ by suffix, atomically."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        write_ply(path, mesh)
    elif suffix == ".obj":
        write_obj(path, mesh)
    else:
        raise InputError(f"{path}: output must be .ply or .obj")


def split_stage(filler_path, out, max_edge=None, scan_paths=(), tol=None, picture=None):
    """Load, repair, write ``out``; returns the report."""
    t0 = time.perf_counter()
    if Path(out).suffix.lower() not in (".ply", ".obj"):
        raise InputError(f"{out}: output must be .ply or .obj")
    filler = load_mesh(filler_path)
    scan = concatenate([load_mesh(p) for p in scan_paths], name="scan") if scan_paths else None
    if max_edge is None:
        if scan is None:
            raise InputError("give --max-edge M or --scan MESH (the default max edge is the scan's resolution)")
        max_edge = scan_resolution([scan])
    if not max_edge > 0:
        raise InputError(f"--max-edge must be > 0 [m], got {max_edge}")
    extent = float(max(filler.bounds()[1] - filler.bounds()[0]))
    if extent / max_edge > 2e4:
        raise InputError(f"--max-edge {max_edge} m is too small for a filler {extent:.1f} m across "
                         f"(over 10^8 triangles); check the units")
    mesh, face_src, vert_map, labels, report = split_filler(filler, max_edge, scan, tol)
    write_mesh(out, mesh)
    if picture:
        from .pictures import split_picture

        split_picture(picture, filler, max_edge, labels, report)
        report["picture"] = str(picture)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["output"] = str(out)
    return report
