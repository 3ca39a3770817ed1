"""The bake stage: per-vertex shadow masks and SH transfer, laid out in the buffers stage's
buffers and written as baked.glb beside the sky stage's lapse.json."""

import json
import time
from dataclasses import dataclass

import numpy as np

from meshprep.bake import tasks as bake_tasks
from meshprep.bake.shadows import pack_float23, pack_uint32, shadow_bits
from meshprep.bake.transfer import sh_transfer
from meshprep.core.colour import DEFAULT_ALBEDO, REC709_Y
from meshprep.core.mesh import Mesh
from meshprep.core.normals import vertex_normals
from meshprep.core.rays import EmbreeRays
from meshprep.formats.gltf import albedo_key
from meshprep.infra.errors import InputError
from meshprep.runtime.dome import PackageScene, dome_files, scene_document
from meshprep.sky import sh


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


def shade(albedo, normals, bits_t, transfer, entry, bounce=None):
    """Linear radiance (n_verts, 3) of the shading equation (docs/design.md) for one lapse entry
    (:func:`meshprep.runtime.evaluate.radiance` with the entry's sun and sky; ``bounce`` the
    ``_SUNBOUNCE`` basis where the entry has ``sun_bounce_weights``)."""
    from meshprep.runtime.evaluate import radiance

    g = None
    if bounce is not None and "sun_bounce_weights" in entry:
        g = np.asarray(bounce, np.float64) @ np.asarray(entry["sun_bounce_weights"], np.float64)
    return radiance(albedo, normals, bits_t, transfer, entry["sun_direction_enu"], entry["sun_irradiance_rgb"],
                    entry["sky_sh_rgb"], g)


def baked_picture(path, scene, mesh, normals, bits, transfer, lapse, size=(512, 0), bounce=None):
    """The baked scene at the sunlit entry nearest to noon, through each window from the
    room's centre (off-axis), side by side, at the entry's auto exposure (``size`` as
    :func:`~meshprep.runtime.renderer.view_sizes` takes it: 512 wide at the window's aspect); ``bits`` the shadow
    state per step (a soft sun's shares where there is one), ``bounce`` the bounced
    sunlight's basis where there is one."""
    import imagecodecs

    from meshprep.runtime.raster import render_vertex_values, tone_map

    entries = lapse["entries"]
    entry = entries[int(np.argmax([e["sun_elevation_deg"] for e in entries]))]
    albedo = mesh.albedo.astype(np.float64) if mesh.albedo is not None else np.full((mesh.n_verts, 3), DEFAULT_ALBEDO)
    radiance = shade(albedo, normals, bits[:, entry["shadow_step"]], transfer, entry, bounce)
    from meshprep.runtime.renderer import view_sizes

    views = [tone_map(render_vertex_values(mesh.vertices, mesh.faces, radiance, w, scene.room.center, wh)[0],
                      entry["exposure_stops"]) for w, wh in zip(scene.windows, view_sizes(size, scene.windows))]
    path.write_bytes(imagecodecs.png_encode(np.concatenate(views, axis=1)))
    return entry["time_local"]


@dataclass
class BakeResult:
    """What bake computed, ready to be written as a package (:meth:`write`)."""

    meshes: list  # glTF meshes for :func:`meshprep.formats.gltf.write_glb`
    lapse: dict
    words: dict  # buffer name -> (n_verts, n_words) uint32 shadow words
    picture: object  # Picture of the baked view
    compress: bool = False  # baked.glb with EXT_meshopt_compression
    crs: str = ""  # the scene's reference system, into the GLB's asset extras
    scene: dict = None  # the room, windows and sky dome the package keeps (scene.json)
    domes: dict = None  # {file name: RGBE PNG bytes} of the sky dome (sky/)
    noise: dict = None  # buffer name -> (n_verts,) float32: the sky light's estimated noise per vertex

    def write(self, folder):
        """baked.glb, lapse.json, shadow_uint32.npz, transfer_noise.npz, scene.json with the sky dome's images
        (sky/) and baked_view.png into ``folder``; returns the package as
        :class:`~meshprep.runtime.renderer.BakedPackage` reads it."""
        from meshprep.formats.gltf import write_glb
        from meshprep.infra.atomic import write_bytes, write_npz, write_text
        from meshprep.pipelines.artefacts import lapse_text
        from meshprep.runtime.dome import SCENE_FILE
        from meshprep.runtime.renderer import BakedPackage

        stored = write_glb(folder / "baked.glb", self.meshes, compress=self.compress,
                           extras={"crs": self.crs} if self.crs else None)
        write_text(folder / "lapse.json", lapse_text(self.lapse))
        write_npz(folder / "shadow_uint32.npz", self.words)
        if self.noise is not None:
            write_npz(folder / NOISE_FILE, self.noise)
        if self.domes:
            (folder / "sky").mkdir(exist_ok=True)
        for name, data in (self.domes or {}).items():
            write_bytes(folder / name, data)
        if self.scene is not None:  # last of the package's own files: it names the dome's images
            write_text(folder / SCENE_FILE, json.dumps(self.scene, indent=1) + "\n")
        if self.picture is not None:
            self.picture(folder / "baked_view.png")
        # its scene handed on from memory, not read back: the folder may be renamed (meshprep run)
        scene = PackageScene(self.scene, folder, self.lapse, self.domes) if self.scene is not None else None
        return BakedPackage.from_gltf_meshes(stored, self.lapse, folder, scene=scene)


NOISE_FILE = "transfer_noise.npz"  # per buffer: the standard deviation of each vertex's sky irradiance


def mean_sky_luminance(lapse):
    """The SH (n_coef,) of the day's mean sky, luminance (Rec. 709): the sky under which the
    transfer's noise per vertex is measured."""
    S = np.array([e["sky_sh_rgb"] for e in lapse["entries"]], np.float64)  # (entries, n_coef, 3)
    return S.mean(axis=0) @ REC709_Y


def _sun_shadows(cast, steps, samples):
    """The shadow bits per vertex and step — ``cast(directions)`` gives (bits, report) for one
    direction a step — and, with ``samples`` > 1, a soft sun's second bit-plane: the bits are
    then whether at least half of the disc is visible (:mod:`meshprep.bake.softsun`).
    Returns (bits, report, soft or None)."""
    if samples <= 1:
        bits, report = cast(steps)
        return bits, report, None
    from meshprep.bake import softsun

    seen = None
    totals = {}
    for d in softsun.disc_directions(steps, samples):
        b, rep = cast(d)
        seen = b.astype(np.uint16) if seen is None else seen + b
        for k in ("shadow_rays", "skipped_sun_down", "skipped_facing_away", "shadow_seconds"):
            totals[k] = totals.get(k, 0) + rep[k]
    level = softsun.levels(seen / samples)
    bits, soft = softsun.planes(level)
    rep.update(totals)
    rep["shadow_seconds"] = round(rep["shadow_seconds"], 3)
    seconds = rep["shadow_seconds"]
    rep["shadow_rays_per_second"] = round(rep["shadow_rays"] / seconds, 1) if seconds else None
    counts = np.bincount(level.ravel(), minlength=4)
    rep["soft_sun"] = {"samples": int(samples), "sun_diameter_deg": softsun.SUN_DIAMETER_DEG,
                       "levels": [0, 1 / 3, 2 / 3, 1], "attribute": "_SHADOWSOFT",
                       "vertex_steps_per_level": counts.tolist(),
                       "penumbra_share": round(float(counts[1:3].sum() / max(1, counts[1:].sum())), 6),
                       "vertices_in_penumbra": int(((level == 1) | (level == 2)).any(axis=1).sum()),
                       "hard_bit": "at least half of the disc visible"}
    return bits, rep, soft


def _change_times(mesh, normals, bits, lapse, rays, shadow_report, progress):
    """The ``_SHADOWTIME`` words (:mod:`meshprep.bake.shadowtimes`) and their figures."""
    from meshprep.bake import shadowtimes as st

    with progress.task("shadow change times", total=1) as advance:
        path = st.SunPath(lapse)
        v, t, part, figures = st.change_times(mesh.vertices, normals, bits, path, rays,
                                              shadow_report["ray_offset_m"])
        times, dropped = st.pack(mesh.n_verts, v, t, part, figures["subdivisions"])
        advance()
    return times, st.figures(mesh.n_verts, figures, dropped, len(np.unique(v)), bits.shape[1], lapse,
                             path.interpolation_error_deg())


def reference_system(scene, chunks):
    """The model's reference system: the manifest's ``[site] crs``, else the one its CityJSON
    chunks name (``metadata.referenceSystem``), else ""."""
    if scene.site.crs:
        return scene.site.crs
    found = {str(c.meta["crs"]) for c in chunks if c.meta.get("crs")}
    return found.pop() if len(found) == 1 else ""


def bake_stage(inputs, params, progress):
    """inputs: ``mesh`` (the runtime mesh), ``scene``, ``lapse`` (the sky stage's table),
    ``buffers`` (the buffers stage's layout of ``mesh``), and the full-resolution occluders
    ``chunks``, ``ground``, ``filler`` (the repaired one); outputs: ``package``
    (:class:`BakeResult`)."""
    t0 = time.perf_counter()
    scene, mesh, lapse, layout = inputs["scene"], inputs["mesh"], inputs["lapse"], inputs["buffers"]
    from meshprep.bake.transfer import check_transfer_memory

    check_transfer_memory(mesh.n_verts, params["transfer_rays"])  # before the shadow rays
    scene.check_model_bounds(mesh.bounds(), name=mesh.name)
    for b in layout:
        if not b.matches(mesh):
            raise InputError(f"{mesh.name}: the buffers given ({b.name} and maybe others) were not cut from this "
                             "mesh; give the folder `meshprep buffers` wrote for it")
    if sum(len(b.face_src) for b in layout) != mesh.n_faces:
        raise InputError(f"{mesh.name}: the buffers given hold {sum(len(b.face_src) for b in layout):,} faces, the "
                         f"mesh {mesh.n_faces:,}; give the folder `meshprep buffers` wrote for it")
    order = lapse["sh_order"]
    per = lapse["sky_per_step"]
    steps = np.array([e["sun_direction_enu"] for e in lapse["entries"][::per]], np.float64)
    threads = params["threads"]
    chunk_list = list(inputs["chunks"])  # read once (a scene's chunk files are read when asked for)
    crs = reference_system(scene, chunk_list)
    # the occluders: every chunk a geometry of its own, not joined into one more copy of the
    # scan (no ray here asks which geometry it hit; the scene's float32 vertices are the same)
    occluding = [*chunk_list, inputs["ground"], inputs["filler"]]
    del chunk_list
    scheduler = params.get("scheduler")
    occluders = None if scheduler else EmbreeRays(occluding, threads)
    if occluders is not None:  # Embree holds its own float32 copy: the float64 chunks can go
        occluding = None
    normals = vertex_normals(mesh.vertices, mesh.faces)
    if mesh.textured:  # the interreflections see each vertex's mean albedo over its own footprint
        from meshprep.core.texture import vertex_albedo

        mesh = Mesh(mesh.vertices, mesh.faces, vertex_albedo(mesh), mesh.name, dict(mesh.meta),
                    **mesh.texture_fields(slice(None)))
    import contextlib

    with contextlib.ExitStack() as stack:  # the rays as tasks on a Dask cluster where asked: the same results
        runner = None
        if scheduler:
            from meshprep.infra import cluster

            c = stack.enter_context(cluster.connect(scheduler))
            blocks = -(-mesh.n_verts // bake_tasks.SHADOW_BLOCK)
            with progress.task(f"shadow rays on {c.workers} workers", total=blocks * params["sun_samples"]) \
                    as advance:
                bits, shadow_report, soft = _sun_shadows(
                    lambda d: bake_tasks.shadow_bits(c, mesh.vertices, normals, d, occluding, advance), steps,
                    params["sun_samples"])
            if params.get("continuous_shadows"):  # a few rays a change: on this machine
                local = EmbreeRays(occluding, threads)
                try:
                    times, shadow_report["continuous_shadows"] = _change_times(mesh, normals, bits, lapse, local,
                                                                               shadow_report, progress)
                finally:
                    local.close()
        else:
            try:
                with progress.task("shadow rays", total=params["sun_samples"]) as advance:
                    def cast(d):
                        out = shadow_bits(mesh.vertices, normals, d, occluders)
                        advance()
                        return out

                    bits, shadow_report, soft = _sun_shadows(cast, steps, params["sun_samples"])
                if params.get("continuous_shadows"):
                    times, shadow_report["continuous_shadows"] = _change_times(mesh, normals, bits, lapse, occluders,
                                                                               shadow_report, progress)
            finally:
                occluders.close()
        receivers = EmbreeRays([mesh], 1 if scheduler else threads)  # on a cluster: its extent only
        try:
            label = f"SH transfer on {c.workers} workers" if scheduler else "SH transfer"
            with progress.task(label, total=-(-mesh.n_verts // 4096) if scheduler else 1) as advance:
                if scheduler:
                    runner = bake_tasks.transfer_blocks(c, advance)
                transfer, transfer_report, *matrix = sh_transfer(
                    mesh.vertices, normals, mesh.faces, mesh.albedo, receivers, order,
                    transfer_rays=params["transfer_rays"], bounces=params["bounces"], seed=params["seed"],
                    map_blocks=runner, keep_matrix=bool(params.get("bounced_sun")),
                    adaptive=float(params.get("adaptive_transfer") or 0.0), sky=mean_sky_luminance(lapse))
                noise = transfer_report.pop("noise_per_vertex")
                if runner is None:
                    advance()
        finally:
            receivers.close()
        if runner is not None:
            transfer_report["transfer_cluster"] = runner.report
    bounce = None
    if params.get("bounced_sun"):  # the sunlight after the bounces, per step, fitted by four functions of the day
        from meshprep.bake import softsun, sunbounce

        with progress.task("bounced sunlight", total=1) as advance:
            state = softsun.visible_share(bits, soft) if soft is not None else bits
            bounce, weights, transfer_report["bounced_sun"] = sunbounce.sun_bounce(
                matrix[0], normals, steps, state, params["bounces"])
            lapse = dict(lapse, entries=[dict(e, sun_bounce_weights=w)
                                         for e, w in zip(lapse["entries"], sunbounce.entry_weights(weights, lapse))])
            advance()
    masks = pack_float23(bits)
    words = pack_uint32(bits)
    soft_masks = pack_float23(soft) if soft is not None else None
    albedo = mesh.albedo if mesh.albedo is not None else np.full((mesh.n_verts, 3), DEFAULT_ALBEDO, np.float32)
    gl, shadow_words, noise_words = [], {}, {}
    for b in layout:
        v = b.vert_src
        # POSITION in float64: write_glb stores it relative to its origin
        atlas = int(mesh.material[v[0]]) if mesh.textured and len(v) else -1
        attrs = {"POSITION": mesh.vertices[v], "NORMAL": normals[v].astype(np.float32),
                 albedo_key(atlas >= 0): albedo[v].astype(np.float32)}
        attrs.update(vec4_attributes("_SHADOWMASK", masks[v]))
        attrs.update(vec4_attributes("_SHTRANSFER", transfer[v]))
        if params.get("continuous_shadows"):
            attrs["_SHADOWTIME"] = times[v]
        if soft is not None:
            attrs.update(vec4_attributes("_SHADOWSOFT", soft_masks[v]))
        if bounce is not None:
            attrs["_SUNBOUNCE"] = bounce[v]
        if atlas >= 0:  # one atlas per buffer (the buffers stage cut them so)
            attrs["TEXCOORD_0"] = np.stack([mesh.uv[v, 0], 1.0 - mesh.uv[v, 1]], axis=1).astype(np.float32)
        gl.append({"name": b.name, "indices": b.faces, "attributes": attrs,
                   "texture": mesh.textures[atlas] if atlas >= 0 else None})
        shadow_words[b.name] = words[v]
        noise_words[b.name] = noise[v]
    from meshprep.bake import softsun
    from meshprep.pipelines.artefacts import Picture

    state = softsun.visible_share(bits, soft) if soft is not None else bits
    picture = Picture(baked_picture, (scene, mesh, normals, state, transfer, lapse, (512, 0), bounce))
    seconds = time.perf_counter() - t0
    rays = shadow_report["shadow_rays"] + transfer_report["transfer_rays"]
    probes = lapse.get("probes", [])
    entry = lapse["entries"][int(np.argmax([e["sun_elevation_deg"] for e in lapse["entries"]]))]
    report = {"stage": "bake", "input_triangles": int(mesh.n_faces), "output_triangles": int(mesh.n_faces),
              "vertices": int(mesh.n_verts), "shadow_steps": len(steps), "sh_order": order,
              "sh_coefficients": list(sh.NAMES[: sh.n_coefficients(order)]), **shadow_report, **transfer_report,
              "rays_cast": int(rays), "rays_per_second": round(rays / seconds, 1),
              "threads": receivers.threads,
              "buffers": len(layout), "lit_share": round(float(bits.mean()), 6),
              "sky": {"probes": len(probes), "probes_with_sun": sum(1 for p in probes if p.get("sun_found")),
                      "entries": len(lapse["entries"])},
              "picture_time": entry["time_local"], "seconds": round(seconds, 3)}
    report["compressed"] = bool(params.get("compress", False))
    if mesh.textured:  # embedded in baked.glb: one image per atlas a buffer uses
        used = {id(m["texture"]): m["texture"] for m in gl if m.get("texture") is not None}
        report["textures"] = {"atlases_embedded": len(used), "textured_buffers": sum(
            1 for m in gl if m.get("texture") is not None),
            "image_bytes": int(sum(len(t.image_bytes()[0]) for t in used.values()))}
    with progress.task("sky dome", total=None) as advance:  # the package's own sky: it draws without the scene
        sky_doc, domes = dome_files(scene, lapse, advance)
    package_scene = dict(scene_document(scene), sky=sky_doc)
    report["sky_dome"] = {"source": sky_doc["source"], "images": len(domes),
                          "bytes": int(sum(len(d) for d in domes.values()))}
    report["seconds"] = round(time.perf_counter() - t0, 3)  # the dome's probes read too
    return {"package": BakeResult(gl, lapse, shadow_words, picture, bool(params.get("compress", False)),
                                  crs, package_scene, domes, noise_words)}, report


def bake_summary(r):
    line = (f"{r['vertices']:,} vertices x {r['shadow_steps']} shadow steps ({r['shadow_rays']:,} shadow rays, "
            f"{r['skipped_sun_down'] + r['skipped_facing_away']:,} skipped), {r['transfer_rays']:,} transfer rays, "
            f"{r['bounces']} bounces; {r['rays_per_second'] / 1e6:.2f} M rays/s on {r['threads']} threads")
    extra = []
    if "soft_sun" in r:
        extra.append(f"soft sun, {r['soft_sun']['samples']} rays")
    if "continuous_shadows" in r:
        extra.append(f"continuous shadows, {r['continuous_shadows']['changes_stored']:,} changes "
                     f"(± {60 * r['continuous_shadows']['tolerance_minutes']:.0f} s)")
    if "bounced_sun" in r:
        extra.append(f"bounced sunlight (fit error {100 * r['bounced_sun']['relative_error']:.0f} %)")
    return line + ("; " + ", ".join(extra) if extra else "")
