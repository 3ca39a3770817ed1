"""The baked shading against a Mitsuba 3 path-traced reference, through a window.

    python bench/validate_bake.py [--scene DIR] [--scan MESH] [--entry K] [--spp 256] [--order 1] [--out DIR]

Scene: the small synthetic temple (chunks welded) and its ground, baked here with shadows
and transfer cast against that same mesh. One lapse entry gives the sun (direction, RGB
irradiance) and the sky (the nearest probe, sun masked out, as an environment map).

- meshprep: the shading equation per vertex in numpy, radiance = albedo / pi * (b E max(0, n.l)
  + sum_i T_i S_i), drawn with the window's off-axis projection (moderngl, float32 target).
- Mitsuba 3 (``scalar_rgb``): the same mesh, per-vertex albedo (diffuse), a directional sun and
  the masked probe as an envmap, from the same eye. The seed's equation has the sun's direct
  light and the sky's light with interreflections, but no bounced sunlight, so the reference
  is the sum of two renders: sun with the ``direct`` integrator, sky with ``path``
  (max_depth 6). A third render (``path`` with both, at ``--full-spp``, four times the samples:
  the sun's bounced light is the noisiest term) shows what bounced sunlight adds.

Reports the relative RMSE over the pixels the model covers, and writes the images side by
side (PNG, one exposure: meshprep, the model reference, full path tracing, the per-pixel error
x 4, the sun term's error x 4).

The lighting options are measured too (``options``): bounced sunlight (exact at the step, and
its rank-4 fit over the day as bake stores it; against full path tracing), a soft sun (8 rays
over the disc; the reference's sun is a point), the sun per pixel (a shadow ray a sample, the
limit; and the runtimes' own sun map, ``runtime_sun_map``, as ``meshprep render`` draws it),
and with ``--refine B`` every figure on the mesh refined where the light changes (the refine
stage). ``error_split`` gives the sun's direct term
and the sky's term apart, each against its own reference render.

The sky term's transfer is estimated twice at the same rays: uniformly (every vertex
``--rays``) and adaptively (``--adaptive`` of them held back and cast where the estimated noise
is largest, as ``bake --adaptive-transfer``): ``options.adaptive_transfer``, the sky term of each
in ``error_split``, and the estimated noise per vertex of each in ``transfer_noise``. ``--scan
MESH`` stands a real scan on the ground in the temple's place: a scene that is not the temple.

``reference_noise``: every reference render is made again with another seed; the difference of
the two is sqrt(2) times one render's noise — the floor under every figure, per term (sun
direct, sky with interreflections, full path tracing). Each headline figure is also given less
that noise in quadrature (``*_less_noise``): the part that is meshprep's.
"""

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import scene_folder


def render_vertex_radiance(mesh, radiance, window, eye, size, supersample=1):
    """The per-vertex radiance rasterised (float32), and the coverage; with ``supersample``
    k, rendered at k x k samples a pixel and box-filtered as Mitsuba's film filters its
    samples (the coverage: pixels all of whose samples are covered)."""
    from meshprep.runtime.raster import render_vertex_values

    k = int(supersample)
    img, cover = render_vertex_values(mesh.vertices, mesh.faces, radiance, window, eye, (size[0] * k, size[1] * k))
    if k == 1:
        return img, cover
    H, W = size[1], size[0]
    img = img.reshape(H, k, W, k, -1).mean(axis=(1, 3))
    return img, cover.reshape(H, k, W, k).all(axis=(1, 3))


def per_pixel_sun(mesh, albedo, normals, l, E, rest, rays, window, eye, size, supersample=1):
    """The image with the sun's direct term per pixel (each sample's point, normal and albedo
    interpolated, its visibility a shadow ray toward the sun: the limit a shadow map tends to)
    over ``rest``, the per-vertex radiance without it (the sky, bounced light), box-filtered."""
    from meshprep.bake.shadows import shadow_bits
    from meshprep.runtime.raster import render_vertex_values

    k = int(supersample)
    big = (size[0] * k, size[1] * k)
    pos, cover = render_vertex_values(mesh.vertices, mesh.faces, mesh.vertices, window, eye, big)
    nrm = render_vertex_values(mesh.vertices, mesh.faces, normals, window, eye, big)[0]
    alb = render_vertex_values(mesh.vertices, mesh.faces, albedo, window, eye, big)[0]
    img = render_vertex_values(mesh.vertices, mesh.faces, rest, window, eye, big)[0].astype(np.float64)
    p = pos[cover].astype(np.float64)
    n = nrm[cover].astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    vis = shadow_bits(p, n, np.asarray(l, np.float64)[None], rays)[0][:, 0]
    img[cover] += alb[cover] / math.pi * np.asarray(E)[None] * (np.clip(n @ l, 0, None) * vis)[:, None]
    H, W = size[1], size[0]
    return img.reshape(H, k, W, k, -1).mean(axis=(1, 3))


def runtime_sun_map(mesh, albedo, normals, l, E, rest, bits, window, eye, size, supersample=1):
    """The image the runtimes draw with the sun's map (``meshprep render``'s default): the
    renderer's own per-pixel share of the sun's disc (GLSL, the map drawn from the sun, the
    step's baked bits as its fallback) times the per-vertex sun term, over ``rest``, the
    per-vertex radiance without the sun; box-filtered."""
    from meshprep.bake.shadows import pack_float23
    from meshprep.runtime.evaluate import StepConstants
    from meshprep.runtime.raster import render_vertex_values
    from meshprep.runtime.renderer import BakedPackage, Renderer

    k = int(supersample)
    big = (size[0] * k, size[1] * k)
    n = mesh.n_verts
    mask = np.zeros((n, 4), np.float32)
    mask[:, :1] = pack_float23(np.asarray(bits, bool)[:, :1])
    buf = {"name": "scene", "indices": mesh.faces, "position": mesh.vertices, "normal": normals.astype(np.float32),
           "albedo": albedo.astype(np.float32), "mask": mask, "transfer": np.zeros((n, 12), np.float32),
           "texture": None, "times": None, "soft": None, "bounce": None}
    lapse = {"entries": [{"index": 0, "shadow_step": 0}], "sky_per_step": 1, "shadow_steps": 1, "sh_order": 1}
    c = StepConstants(index=0, step=0, word=0, divisor=1.0, sun_direction=np.asarray(l, np.float32),
                      sun_rgb=np.asarray(E, np.float32), sky_sh=np.zeros((4, 3), np.float32), stops=0.0)
    r = Renderer(BakedPackage([buf], lapse, "."), big)
    try:
        share = np.nan_to_num(r.sun_share(window, eye, c, big))
    finally:
        r.release()
    sun = albedo / math.pi * np.asarray(E)[None] * np.clip(normals @ l, 0, None)[:, None]
    img = render_vertex_values(mesh.vertices, mesh.faces, rest, window, eye, big)[0].astype(np.float64)
    img += share[..., None] * render_vertex_values(mesh.vertices, mesh.faces, sun, window, eye, big)[0]
    H, W = size[1], size[0]
    return img.reshape(H, k, W, k, -1).mean(axis=(1, 3))


def mitsuba_render(mesh, albedo, normals, eye, window, size, spp, sun_dir, sun_rgb, env, integrator, seed=0):
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    m = mi.Mesh("scene", vertex_count=mesh.n_verts, face_count=mesh.n_faces, has_vertex_normals=True)
    params = mi.traverse(m)
    params["vertex_positions"] = (mesh.vertices - eye).astype(np.float32).ravel()
    params["faces"] = mesh.faces.astype(np.uint32).ravel()
    params["vertex_normals"] = normals.astype(np.float32).ravel()
    params.update()
    m.add_attribute("vertex_color", 3, albedo.astype(np.float32).ravel())
    ply = Path(tempfile.mkdtemp()) / "scene.ply"
    m.write_ply(str(ply))
    # our equirect frame -> Mitsuba's envmap frame (its +Y up, u = 0 at -Z, u = 1/4 at +X)
    to_world = mi.ScalarTransform4f([[-1, 0, 0, 0], [0, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    fov = math.degrees(2 * math.atan(0.5 * window.height / float((window.center - eye) @ (-window.normal))))
    target = window.center - eye
    scene = {"type": "scene", "integrator": integrator,
             "sensor": {"type": "perspective", "fov": fov, "fov_axis": "y",
                        "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 0], target=target.tolist(),
                                                                   up=(window.v / window.height).tolist()),
                        "film": {"type": "hdrfilm", "width": size[0], "height": size[1], "rfilter": {"type": "box"}},
                        "sampler": {"type": "independent", "sample_count": spp, "seed": seed}},
             "shape": {"type": "ply", "filename": str(ply), "face_normals": False,
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}}}
    if sun_rgb is not None:
        scene["sun"] = {"type": "directional", "direction": (-np.asarray(sun_dir)).tolist(),
                        "irradiance": {"type": "rgb", "value": np.asarray(sun_rgb, float).tolist()}}
    if env is not None:
        scene["sky"] = {"type": "envmap", "bitmap": mi.Bitmap(env.astype(np.float32)), "to_world": to_world}
    return np.array(mi.render(mi.load_dict(scene)), dtype=np.float64)[..., :3]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="a synthetic scene folder (default: synthesise small)")
    ap.add_argument("--entry", type=int, default=60, help="lapse entry (time of day)")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--full-spp", type=int, default=None,
                    help="samples a pixel of the full path tracing (the noisiest reference: the sun's light after "
                         "its bounces) [default: 4 x --spp]")
    ap.add_argument("--no-noise-floor", dest="noise_floor", action="store_false",
                    help="skip rendering every reference again with another seed (its noise, the floor under "
                         "every figure)")
    ap.add_argument("--order", type=int, default=1)
    ap.add_argument("--rays", type=int, default=256)
    ap.add_argument("--out", default="validate_bake")
    ap.add_argument("--supersample", type=int, default=4,
                    help="meshprep's picture at k x k samples a pixel, box-filtered as Mitsuba's film filters "
                         "(1: one sample a pixel — the silhouettes' aliasing then counts as error)")
    ap.add_argument("--scan", default=None,
                    help="a real scan (any mesh meshprep reads) stood on the scene's ground in the temple's place, "
                         "scaled to --scan-height, instead of the temple: a scene that is not the temple")
    ap.add_argument("--scan-up", default="z", choices=("x", "y", "z"), help="the scan's axis that points up")
    ap.add_argument("--scan-height", type=float, default=12.0, help="the scan's height [m]")
    ap.add_argument("--adaptive", type=float, default=0.5,
                    help="the share of the transfer rays the adaptive estimate holds back for the noisiest vertices "
                         "(measured beside the uniform one, at the same rays; 0: not measured)")
    ap.add_argument("--refine", type=float, default=0.0,
                    help="refine the mesh where the light changes first (the refine stage), this share more triangles")
    args = ap.parse_args(argv)

    from meshprep.bake.shadows import shadow_bits
    from meshprep.bake.transfer import sh_transfer
    from meshprep.core.colour import DEFAULT_ALBEDO
    from meshprep.core.mesh import Mesh, concatenate, weld
    from meshprep.core.normals import vertex_normals
    from meshprep.core.rays import EmbreeRays
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh
    from meshprep.formats.probes import probe_geometry, read_probe
    from meshprep.pipelines.command import run_files
    from meshprep.sky.encode import encode_probe, mask_sun

    folder = scene_folder(args.scene, "small")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = load_scene(folder / "scene.toml")
    temple, _ = weld(concatenate([load_mesh(p) for p in scene.model.chunks]))
    scan_name = None
    if args.scan:  # the scan, its base on the ground at the temple's centre, its height --scan-height
        scan = load_mesh(args.scan)
        scan_name = Path(args.scan).name
        if args.scan_up != "z":  # a right-handed turn that takes the scan's up axis to z
            turn = {"x": [[0, 1, 0], [0, 0, 1], [1, 0, 0]], "y": [[1, 0, 0], [0, 0, -1], [0, 1, 0]]}[args.scan_up]
            scan = Mesh(scan.vertices @ np.array(turn, np.float64).T, scan.faces, None, scan.name)
        lo, hi = scan.bounds()
        k = args.scan_height / float(hi[2] - lo[2])
        base = temple.bounds()
        at = np.array([(base[0][0] + base[1][0]) / 2, (base[0][1] + base[1][1]) / 2, base[0][2]])
        V = (scan.vertices - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) * k + at
        temple = Mesh(V, scan.faces, np.full((scan.n_verts, 3), DEFAULT_ALBEDO, np.float32), "scan")
    mesh = concatenate([temple, load_mesh(scene.model.ground)], name="scene")
    albedo = mesh.albedo.astype(np.float64)
    N = vertex_normals(mesh.vertices, mesh.faces)
    lapse_path = out / "lapse.json"
    run_files("sky", {"scene": folder / "scene.toml"}, {"lapse": lapse_path}, order=args.order)
    lapse = json.loads(lapse_path.read_text())
    entry = lapse["entries"][args.entry]
    l = np.array(entry["sun_direction_enu"])
    E = np.array(entry["sun_irradiance_rgb"])
    S = np.array(entry["sky_sh_rgb"])  # (n_coef, 3)
    steps = np.array([e["sun_direction_enu"] for e in lapse["entries"][::lapse["sky_per_step"]]])
    step = entry["shadow_step"]
    rays = EmbreeRays([mesh])
    refined = None
    if args.refine > 0:  # the refine stage's refinement, against the mesh itself
        from meshprep.bake.refine import refine

        sun_rgb = np.array([e["sun_irradiance_rgb"] for e in lapse["entries"][::lapse["sky_per_step"]]])
        triangles = mesh.n_faces
        mesh, refined = refine(mesh, steps, sun_rgb, lambda V, n: shadow_bits(V, n, steps, rays)[0],
                               budget=args.refine)
        refined["input_triangles"] = triangles
        rays.close()
        rays = EmbreeRays([mesh])
        albedo = mesh.albedo.astype(np.float64)
        N = vertex_normals(mesh.vertices, mesh.faces)
    from meshprep.pipelines.bake import mean_sky_luminance

    sky_w = mean_sky_luminance(lapse)  # the noise per vertex is measured under the day's mean sky
    t = time.perf_counter()
    bits, _ = shadow_bits(mesh.vertices, N, l[None], rays)
    T, trep, M = sh_transfer(mesh.vertices, N, mesh.faces, mesh.albedo, rays, args.order, args.rays, 4,
                             keep_matrix=True, sky=sky_w)
    t_bake = time.perf_counter() - t
    # the same rays placed where the estimate is noisy (bake --adaptive-transfer)
    Ta, arep = (sh_transfer(mesh.vertices, N, mesh.faces, mesh.albedo, rays, args.order, args.rays, 4,
                            adaptive=args.adaptive, sky=sky_w) if args.adaptive > 0 else (T, trep))
    sky_light = T.astype(np.float64) @ S
    irradiance = bits[:, :1] * E[None] * np.clip(N @ l, 0, None)[:, None] + sky_light
    radiance = albedo / math.pi * irradiance

    # the options: bounced sunlight (exact at the step, and its rank-4 fit over the day's
    # steps, as bake stores it) and a soft sun (8 rays over the disc)
    from meshprep.bake import softsun, sunbounce
    from meshprep.pipelines.bake import _sun_shadows

    day_bits, _ = shadow_bits(mesh.vertices, N, steps, rays)
    G = sunbounce.bounced(M, sunbounce.direct_light(N, steps, day_bits), 4)
    U, W, fit = sunbounce.fit(G)
    hard, _, soft = _sun_shadows(lambda d: shadow_bits(mesh.vertices, N, d[step:step + 1], rays), steps, 8)
    share = softsun.visible_share(hard, soft)[:, 0].astype(np.float64)
    variants = {
        "seed": radiance,
        "bounced_sun_exact": radiance + albedo / math.pi * G[:, step:step + 1] * E[None],
        "bounced_sun": radiance + albedo / math.pi * (U.astype(np.float64) @ W[:, step])[:, None] * E[None],
        "soft_sun": albedo / math.pi * (share[:, None] * E[None] * np.clip(N @ l, 0, None)[:, None] + sky_light),
        "adaptive_transfer": radiance + albedo / math.pi * ((Ta.astype(np.float64) - T.astype(np.float64)) @ S),
    }

    # a virtual window in the room facing the temple (so the comparison sees the temple), the
    # eye on its axis: a symmetric frustum that Mitsuba's pinhole reproduces exactly
    from meshprep.core.room import Window

    look = temple.bounds().mean(axis=0) - scene.room.center
    look[2] = 0.0
    look /= np.linalg.norm(look)
    right = np.cross(look, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    width = 2.0
    centre = scene.room.center + 2.0 * look + np.array([0.0, 0.0, 2.0])
    window = Window(centre - 0.5 * width * right - np.array([0, 0, 0.375 * width]), width * right,
                    np.array([0.0, 0.0, 0.75 * width]), (1024, 768), "validation")
    eye = window.center + 2.0 * window.normal
    size = (256, 192)
    ss = args.supersample
    ours, covered = render_vertex_radiance(mesh, radiance, window, eye, size, ss)
    images = {k: render_vertex_radiance(mesh, v, window, eye, size, ss)[0] for k, v in variants.items()}
    sun_only = render_vertex_radiance(mesh, radiance - albedo / math.pi * sky_light, window, eye, size, ss)[0]
    # the sun per pixel (a shadow ray a sample) over the per-vertex sky, and with the bounced sun
    sky_rad = albedo / math.pi * sky_light
    pixel_images = {
        "per_pixel_sun": per_pixel_sun(mesh, albedo, N, l, E, sky_rad, rays, window, eye, size, ss),
        "per_pixel_sun_bounced_sun": per_pixel_sun(
            mesh, albedo, N, l, E, sky_rad + albedo / math.pi * (U.astype(np.float64) @ W[:, step])[:, None] * E[None],
            rays, window, eye, size, ss)}
    images.update(pixel_images)
    # the runtimes' sun map (render's default) over the per-vertex sky, and with the bounced sun
    bounce_rad = albedo / math.pi * (U.astype(np.float64) @ W[:, step])[:, None] * E[None]
    images["runtime_sun_map"] = runtime_sun_map(mesh, albedo, N, l, E, sky_rad, bits, window, eye, size, ss)
    images["runtime_sun_map_bounced_sun"] = runtime_sun_map(mesh, albedo, N, l, E, sky_rad + bounce_rad, bits, window,
                                                            eye, size, ss)

    probe = read_probe(scene.sky.probes[0].parent / entry["sky_image"])
    d, omega = probe_geometry(probe, "equirect")
    enc = encode_probe(probe, "equirect", args.order)
    env = mask_sun(probe, d, omega, enc["sun"])[0] if enc["sun"]["found"] else probe
    t = time.perf_counter()
    sun_direct = mitsuba_render(mesh, albedo, N, eye, window, size, args.spp, l, E, None, {"type": "direct"})
    sky_path = mitsuba_render(mesh, albedo, N, eye, window, size, args.spp, l, None, env,
                              {"type": "path", "max_depth": 6})
    full_spp = args.full_spp or 4 * args.spp
    full = mitsuba_render(mesh, albedo, N, eye, window, size, full_spp, l, E, env, {"type": "path", "max_depth": 6})
    t_mts = time.perf_counter() - t
    reference = sun_direct + sky_path
    # the reference's own noise: every reference render again with another seed
    again = {}
    if args.noise_floor:
        again = {"sun_direct": mitsuba_render(mesh, albedo, N, eye, window, size, args.spp, l, E, None,
                                              {"type": "direct"}, seed=1),
                 "sky_with_interreflections": mitsuba_render(mesh, albedo, N, eye, window, size, args.spp, l, None,
                                                             env, {"type": "path", "max_depth": 6}, seed=1),
                 "full_path_tracing": mitsuba_render(mesh, albedo, N, eye, window, size, full_spp, l, E, env,
                                                     {"type": "path", "max_depth": 6}, seed=1)}

    lum = np.array([0.2126, 0.7152, 0.0722])
    mask = covered & (reference @ lum > 0)

    def rel_rmse(a, b, where=None):
        where = mask if where is None else where
        return float(np.sqrt(np.mean(((a - b)[where]) ** 2)) / np.mean(b[where]))

    # sunlit pixels: where the reference's direct sun is at least half its median over the view
    direct = sun_direct @ lum
    sunlit = mask & (direct > 0.5 * np.median(direct[mask & (direct > 0)]))

    def blocks(x, k=4):
        H, W = x.shape[:2]
        return x[: H // k * k, : W // k * k].reshape(H // k, k, W // k, k, -1).mean(axis=(1, 3))

    full_blocks = blocks(mask[..., None].astype(float))[..., 0] == 1.0  # blocks wholly covered
    ob, rb = blocks(ours @ lum[:, None])[..., 0], blocks(reference @ lum[:, None])[..., 0]
    block_rmse = float(np.sqrt(np.mean((ob - rb)[full_blocks] ** 2)) / np.mean(rb[full_blocks]))

    result = {"entry": entry["time_local"], "sun_elevation_deg": entry["sun_elevation_deg"], "sh_order": args.order,
              "transfer_rays": args.rays, "spp": args.spp, "full_path_tracing_spp": full_spp, "supersample": ss,
              "pixels_compared": int(mask.sum()),
              "relative_rmse_vs_model_reference": rel_rmse(ours, reference),
              "relative_rmse_luminance": float(np.sqrt(np.mean(((ours - reference) @ lum)[mask] ** 2))
                                               / np.mean((reference @ lum)[mask])),
              "relative_rmse_luminance_4x4_blocks": block_rmse,
              "sunlit_pixels": int(sunlit.sum()), "relative_rmse_sunlit_pixels": rel_rmse(ours, reference, sunlit),
              "relative_rmse_vs_full_path_tracing": rel_rmse(ours, full),
              "bounced_sunlight_share": float(np.mean(((full - reference) @ lum)[mask]) / np.mean((full @ lum)[mask])),
              "bake_seconds": round(t_bake, 2), "mitsuba_seconds": round(t_mts, 2),
              "error_split": {  # each term against its own reference render, over the model's mean
                  "sun_direct": float(np.sqrt(np.mean(((sun_only - sun_direct) @ lum)[mask] ** 2))
                                      / np.mean((reference @ lum)[mask])),
                  "sky_with_interreflections": float(np.sqrt(np.mean((((ours - sun_only) - sky_path) @ lum)[mask] ** 2))
                                                     / np.mean((reference @ lum)[mask])),
                  "sky_with_interreflections_adaptive_transfer": float(np.sqrt(np.mean(
                      (((images["adaptive_transfer"] - sun_only) - sky_path) @ lum)[mask] ** 2))
                      / np.mean((reference @ lum)[mask]))},
              "bounced_sun_fit": fit, "triangles": int(mesh.n_faces), "refine": refined, "scan": scan_name,
              "scan_up": args.scan_up if args.scan else None, "scan_height_m": args.scan_height if args.scan else None,
              "transfer_noise": {"uniform": trep["noise"], "adaptive": arep["noise"],
                                 "uniform_rays": trep["transfer_rays"], "adaptive_rays": arep["transfer_rays"]},
              "options": {k: {"relative_rmse_vs_model_reference": rel_rmse(img, reference),
                              "relative_rmse_sunlit_pixels": rel_rmse(img, reference, sunlit),
                              "relative_rmse_vs_full_path_tracing": rel_rmse(img, full),
                              "relative_rmse_sunlit_vs_full_path_tracing": rel_rmse(img, full, sunlit)}
                          for k, img in images.items()}}
    if again:  # the difference of two seeds: sqrt(2) times one render's noise
        first = {"sun_direct": sun_direct, "sky_with_interreflections": sky_path, "full_path_tracing": full}
        floor = {}
        for name, b in again.items():
            # in each figure's own measure: every channel over the reference's mean (the headline
            # figures, rel_rmse), and luminance over its mean luminance (error_split)
            base = full if name == "full_path_tracing" else reference
            rgb = float(np.sqrt(np.mean(((first[name] - b)[mask]) ** 2)) / np.mean(base[mask]))
            y = float(np.sqrt(np.mean(((first[name] - b) @ lum)[mask] ** 2)) / np.mean((reference @ lum)[mask]))
            floor[name] = {"two_seeds_relative_rmse": rgb, "one_render_noise": rgb / math.sqrt(2.0),
                           "one_render_noise_luminance": y / math.sqrt(2.0)}
        quad = lambda *xs: float(math.sqrt(sum(x * x for x in xs)))  # noqa: E731
        floor["model_reference"] = {"one_render_noise": quad(floor["sun_direct"]["one_render_noise"],
                                                             floor["sky_with_interreflections"]["one_render_noise"])}
        floor["note"] = ("the reference's noise over the model's pixels, relative to its mean: a figure near it "
                         "measures the reference, not meshprep; each figure less this noise (in quadrature) is in "
                         "*_less_noise")
        result["reference_noise"] = floor

        def less(x, noise):
            return float(math.sqrt(max(x * x - noise * noise, 0.0)))

        result["relative_rmse_vs_model_reference_less_noise"] = less(
            result["relative_rmse_vs_model_reference"], floor["model_reference"]["one_render_noise"])
        result["relative_rmse_vs_full_path_tracing_less_noise"] = less(
            result["relative_rmse_vs_full_path_tracing"], floor["full_path_tracing"]["one_render_noise"])
        for term in ("sun_direct", "sky_with_interreflections", "sky_with_interreflections_adaptive_transfer"):
            own = floor[term.replace("_adaptive_transfer", "")]["one_render_noise_luminance"]
            result["error_split"][term + "_less_noise"] = less(result["error_split"][term], own)
        for name, opt in result["options"].items():
            opt["relative_rmse_vs_model_reference_less_noise"] = less(
                opt["relative_rmse_vs_model_reference"], floor["model_reference"]["one_render_noise"])
            opt["relative_rmse_vs_full_path_tracing_less_noise"] = less(
                opt["relative_rmse_vs_full_path_tracing"], floor["full_path_tracing"]["one_render_noise"])
    (out / "validate_bake.json").write_text(json.dumps(result, indent=2))
    import imagecodecs

    scale = 0.5 / float(np.percentile((reference @ lum)[mask], 90))

    def tone(x):
        x = np.clip(x * scale, 0, 1)
        return (np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055) * 255 + 0.5).astype(np.uint8)

    err = np.abs((ours - reference) @ lum) * scale * 4
    err_img = np.stack([np.clip(err, 0, 1)] * 3, -1)
    sun_err = np.abs((sun_only - sun_direct) @ lum) * scale * 4
    sun_img = np.stack([np.clip(sun_err, 0, 1)] * 3, -1)
    sheet = np.concatenate([tone(ours), tone(reference), tone(full), (err_img * 255).astype(np.uint8),
                            (sun_img * 255).astype(np.uint8)], axis=1)
    (out / "validate_bake.png").write_bytes(imagecodecs.png_encode(sheet))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
