"""``meshprep buffers``: numbered OBJ files and one glTF holding every buffer."""

import time

import numpy as np

from meshprep.atomic import output_dir, write_npz
from meshprep.buffers import make_buffers
from meshprep.errors import InputError
from meshprep.gltf import write_glb
from meshprep.meshio import load_mesh, write_obj
from meshprep.progress import Silent


def buffers_stage(mesh_path, outdir, max_triangles=20000, max_vertices=65535, force=True, progress=None,
                  picture=True):
    """Load, partition, write; returns the report."""
    if max_triangles < 1:
        raise InputError(f"--max-triangles must be >= 1, got {max_triangles}")
    progress = progress or Silent()
    t0 = time.perf_counter()
    mesh = load_mesh(mesh_path)
    buffers, report = make_buffers(mesh, max_triangles, max_vertices)
    with output_dir(outdir, force) as tmp:
        with progress.task("writing buffers", total=len(buffers)) as advance:
            gl = []
            for k, b in enumerate(buffers):
                write_obj(tmp / f"buffer_{k:04d}.obj", b.mesh, b.normals)
                attrs = {"POSITION": b.mesh.vertices.astype(np.float32), "NORMAL": b.normals}
                if b.mesh.albedo is not None:
                    attrs["COLOR_0"] = b.mesh.albedo.astype(np.float32)
                gl.append({"name": f"buffer_{k:04d}", "indices": b.mesh.faces, "attributes": attrs})
                advance()
        write_glb(tmp / "buffers.glb", gl)
        write_npz(tmp / "index_maps.npz", {**{f"face_src_{k:04d}": b.face_src for k, b in enumerate(buffers)},
                                           **{f"vert_src_{k:04d}": b.vert_src for k, b in enumerate(buffers)}})
        if picture:
            from .pictures import buffers_picture

            buffers_picture(tmp / "buffers.png", buffers)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["files"] = [f"buffer_{k:04d}.obj" for k in range(len(buffers))] + ["buffers.glb", "index_maps.npz"]
    return report
