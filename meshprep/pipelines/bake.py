"""``meshprep bake``: per-vertex shadow masks and SH transfer, written as baked.glb (one mesh
per ≤20k-triangle buffer) beside the scene's lapse.json."""

import json
import time

import numpy as np

from meshprep.colour import DEFAULT_ALBEDO
from meshprep.atomic import output_dir, write_npz
from meshprep.buffers import make_buffers
from meshprep.errors import InputError
from meshprep.gltf import write_glb
from meshprep.manifest import load_scene
from meshprep.meshio import load_mesh
from meshprep.normals import vertex_normals
from meshprep.progress import Silent
from meshprep.rays import EmbreeRays
from meshprep.shading import sh
from meshprep.shading.shadows import pack_float23, pack_uint32, shadow_bits
from meshprep.shading.transfer import sh_transfer

from .check import load_scene_meshes
from .sky import sky_stage


def vec4_attributes(name, values):
    """Split (n, k) values into glTF VEC4 float attributes ``name``, ``name1``, ... (zero-padded)."""
    values = np.asarray(values, np.float32)
    out = {}
    for j, s in enumerate(range(0, values.shape[1], 4)):
        block = np.zeros((len(values), 4), np.float32)
        part = values[:, s:s + 4]
        block[:, :part.shape[1]] = part
        out[name if j == 0 else f"{name}{j}"] = block
    return out


def shade(albedo, normals, bits_t, transfer, entry):
    """Linear radiance (n_verts, 3) of the DESIGN.md shading equation for one lapse entry
    (:func:`meshprep.shading.evaluate.radiance` with the entry's sun and sky)."""
    from meshprep.shading.evaluate import radiance

    return radiance(albedo, normals, bits_t, transfer, entry["sun_direction_enu"], entry["sun_irradiance_rgb"],
                    entry["sky_sh_rgb"])


def _baked_picture(path, scene, mesh, normals, bits, transfer, lapse, size=(512, 384)):
    """The baked scene at the sunlit entry nearest to noon, through each window from the
    room's centre (off-axis), side by side, at the entry's auto exposure."""
    import imagecodecs

    from meshprep.shading.raster import render_vertex_values, tone_map

    entries = lapse["entries"]
    k = int(np.argmax([e["sun_elevation_deg"] for e in entries]))
    entry = entries[k]
    albedo = mesh.albedo.astype(np.float64) if mesh.albedo is not None else np.full((mesh.n_verts, 3), DEFAULT_ALBEDO)
    radiance = shade(albedo, normals, bits[:, entry["shadow_step"]], transfer, entry)
    views = [tone_map(render_vertex_values(mesh.vertices, mesh.faces, radiance, w, scene.room.center, size)[0],
                      entry["exposure_stops"]) for w in scene.windows]
    (path).write_bytes(imagecodecs.png_encode(np.concatenate(views, axis=1)))
    return entry["time_local"]


def bake_stage(mesh_path, scene_path, outdir, n_rays=256, bounces=4, order=1, max_triangles=20000, seed=0,
               force=True, progress=None, picture=True):
    t0 = time.perf_counter()
    if n_rays < 1:
        raise InputError(f"--rays must be >= 1, got {n_rays}")
    if bounces < 0:
        raise InputError(f"--bounces must be >= 0, got {bounces}")
    progress = progress or Silent()
    scene = load_scene(scene_path)
    mesh = load_mesh(mesh_path, scene.model.units)
    scene.check_model_bounds(mesh.bounds(), name=str(mesh_path))
    with output_dir(outdir, force) as tmp:
        sky_report = sky_stage(scene_path, tmp / "lapse.json", order, progress)
        lapse = json.loads((tmp / "lapse.json").read_text())
        per = lapse["sky_per_step"]
        steps = np.array([e["sun_direction_enu"] for e in lapse["entries"][::per]], np.float64)
        chunks, ground, filler = load_scene_meshes(scene)
        occluders = EmbreeRays([chunks, ground, filler])
        normals = vertex_normals(mesh.vertices, mesh.faces)
        with progress.task("shadow rays", total=1) as advance:
            bits, shadow_report = shadow_bits(mesh.vertices, normals, steps, occluders)
            advance()
        with progress.task("SH transfer", total=1) as advance:
            transfer, transfer_report = sh_transfer(mesh.vertices, normals, mesh.faces, mesh.albedo,
                                                    EmbreeRays([mesh]), order, n_rays, bounces, seed)
            advance()
        masks = pack_float23(bits)
        words = pack_uint32(bits)
        buffers, buffer_report = make_buffers(mesh, max_triangles, normals=normals)
        gl = []
        for k, b in enumerate(buffers):
            attrs = {"POSITION": b.mesh.vertices.astype(np.float32), "NORMAL": b.normals,
                     "COLOR_0": (b.mesh.albedo if b.mesh.albedo is not None
                                 else np.full((b.mesh.n_verts, 3), DEFAULT_ALBEDO, np.float32)).astype(np.float32)}
            attrs.update(vec4_attributes("_SHADOWMASK", masks[b.vert_src]))
            attrs.update(vec4_attributes("_SHTRANSFER", transfer[b.vert_src]))
            gl.append({"name": f"buffer_{k:04d}", "indices": b.mesh.faces, "attributes": attrs})
        write_glb(tmp / "baked.glb", gl)
        write_npz(tmp / "shadow_uint32.npz", {f"buffer_{k:04d}": words[b.vert_src] for k, b in enumerate(buffers)})
        if picture:
            picture_entry = _baked_picture(tmp / "baked_view.png", scene, mesh, normals, bits, transfer, lapse)
    seconds = time.perf_counter() - t0
    rays = shadow_report["shadow_rays"] + transfer_report["transfer_rays"]
    return {"stage": "bake", "input_triangles": int(mesh.n_faces), "output_triangles": int(mesh.n_faces),
            "vertices": int(mesh.n_verts), "shadow_steps": len(steps), "sh_order": order,
            "sh_coefficients": list(sh.NAMES[: sh.n_coefficients(order)]), **shadow_report, **transfer_report,
            "rays_cast": int(rays), "rays_per_second": round(rays / seconds, 1), "buffers": buffer_report["buffers"],
            "lit_share": round(float(bits.mean()), 6), "sky": {k: sky_report[k] for k in ("probes_with_sun", "fitted_vs_spa_deg")},
            "picture_time": picture_entry if picture else None,
            "seconds": round(seconds, 3), "outdir": str(outdir)}
