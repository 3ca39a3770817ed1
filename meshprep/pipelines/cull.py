"""``meshprep cull``: remove every face no point of the room can see through its windows."""

import time
from pathlib import Path

from meshprep.cull import cull
from meshprep.cull.exact import room_inside_model
from meshprep.cull.sampler import RAYS_PER_PIXEL
from meshprep.errors import InputError
from meshprep.manifest import load_scene
from meshprep.mesh import check_mesh
from meshprep.meshio import load_mesh
from meshprep.progress import Silent

from .split import write_mesh


def cull_stage(mesh_path, scene_path, out, occluder_paths=(), validate=0, stride=1, seed=0, rays=None, ring=1,
               double_sided=False, min_new=None, picture=None, progress=None, curve=False):
    """Load, cull, write ``out`` (PLY or OBJ) and, if asked, a picture; returns the report."""
    t0 = time.perf_counter()
    progress = progress or Silent()
    if Path(out).suffix.lower() not in (".ply", ".obj"):
        raise InputError(f"{out}: output must be .ply or .obj")
    for name, value, low in (("--validate", validate, 0), ("--pixel-stride", stride, 1), ("--ring", ring, 0),
                             ("--rays", rays if rays is not None else 0, 0)):
        if value < low:
            raise InputError(f"{name} must be >= {low}, got {value}")
    scene = load_scene(scene_path)
    mesh = check_mesh(load_mesh(mesh_path))
    occluders = [check_mesh(load_mesh(p)) for p in occluder_paths]
    scene.check_model_bounds(mesh.bounds(), name=str(mesh_path))
    if not double_sided and room_inside_model(mesh, scene.room):
        raise InputError(f"{mesh_path}: the room box's centre {scene.room.center.tolist()} lies inside the model "
                         f"(rays from it meet faces from behind in nearly every direction); move [room] in "
                         f"{scene_path} into open space")
    if rays is None:
        rays = RAYS_PER_PIXEL * sum(w.pixels[0] * w.pixels[1] for w in scene.windows)
    with progress.task("culling (passes, phases)", total=None) as advance:
        result = cull(mesh, scene.room, scene.windows, occluders, double_sided, rays, min_new, ring, seed,
                      validate, stride, progress=advance, curve=curve)
    out_mesh, _, _ = mesh.submesh(result.kept, name=Path(out).stem)
    write_mesh(out, out_mesh)
    report = result.report
    report["input"] = str(mesh_path)
    report["occluders"] = [str(p) for p in occluder_paths]
    if picture:
        from .pictures import cull_picture

        cull_picture(picture, scene, mesh, result)
        report["picture"] = str(picture)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["output"] = str(out)
    return report

