"""``meshprep lod``: the scene's chunks, ground and (split) filler, banded and simplified."""

import time
from pathlib import Path

import numpy as np

from meshprep.colour import FILLER_ALBEDO
from meshprep.errors import InputError
from meshprep.lod import lod, new_boundary_edges
from meshprep.manifest import load_scene
from meshprep.mesh import concatenate
from meshprep.split import scan_resolution, split_filler, weld
from meshprep.progress import Silent

from .check import load_scene_meshes
from .split import write_mesh



def scene_model(scene, progress=None):
    """The scene's geometry as one mesh: chunks welded across borders, ground, and the
    filler repaired by split against the chunks. Returns (mesh, parts, split_report)."""
    progress = progress or Silent()
    with progress.task("loading chunks", total=len(scene.model.chunks)) as advance:
        chunks, ground, filler = load_scene_meshes(scene, advance)
    scene.check_model_bounds(chunks.bounds())
    scan, _ = weld(chunks)  # chunk files duplicate their border vertices: identical coordinates
    parts = [("scan", scan)]
    split_report = None
    if filler is not None:
        fixed, _, _, _, split_report = split_filler(filler, scan_resolution([scan]), scan)
        parts.append(("filler", fixed))
    if ground is not None:
        parts.append(("ground", ground))
    meshes = [m for _, m in parts]
    mesh = concatenate(meshes, name="scene", default_albedo=FILLER_ALBEDO)
    labels = np.concatenate([np.full(m.n_faces, k, np.int8) for k, m in enumerate(meshes)])
    return mesh, ([name for name, _ in parts], labels), split_report


def lod_stage(scene_path, out, budget=None, pixel_error=1.0, first_band_m=10.0, picture=None, progress=None,
              enforce=True):
    t0 = time.perf_counter()
    if Path(out).suffix.lower() not in (".ply", ".obj"):
        raise InputError(f"{out}: output must be .ply or .obj")
    if budget is not None and budget < 1:
        raise InputError(f"--budget must be >= 1 triangle, got {budget}")
    if not pixel_error > 0:
        raise InputError(f"--pixel-error must be > 0, got {pixel_error}")
    scene = load_scene(scene_path)
    mesh, (names, labels), split_report = scene_model(scene, progress)
    out_mesh, face_src, vert_map, report = lod(mesh, scene.room, scene.windows, pixel_error, budget, first_band_m,
                                              enforce=enforce)
    cracks = new_boundary_edges(mesh, out_mesh)
    report["new_boundary_edges"] = int(len(cracks))
    report["parts"] = {n: int((labels == k).sum()) for k, n in enumerate(names)}
    report["parts_out"] = {n: int((labels[face_src] == k).sum()) for k, n in enumerate(names)}
    if split_report is not None:
        report["split"] = {k: split_report[k] for k in ("input_triangles", "output_triangles",
                                                        "intersecting_pairs_after", "max_edge_m")}
    write_mesh(out, out_mesh)
    if picture:
        from .pictures import lod_picture

        lod_picture(picture, scene, out_mesh, report)
        report["picture"] = str(picture)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["output"] = str(out)
    return report
