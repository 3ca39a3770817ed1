"""A baked package as a standard glTF with one time's light baked in, for the tools that do
not run meshprep's shader (Blender, three.js, model-viewer, Sketchfab): ``meshprep export``.

What ``render`` computes per vertex for that time — the shadow state, Lambert toward the
sun, the sky's SH through the transfer, the bounced sunlight, the exposure — becomes the
vertex colour (COLOR_0, linear), and every material is ``KHR_materials_unlit``, so a viewer
shows the colour as it is instead of lighting it again. A viewer's output is then

    untextured: COLOR_0                          = clamp(2**stops · ρ/π · E, 0, 1)
    textured:   COLOR_0 · baseColorTexture · factor

while ``render``'s textured fragment is ``clamp(2**stops · E/π · texel · factor, 0, 1)``: the
light alone may exceed 1 where the texel is dark, and glTF's colours cannot. Each atlas is
therefore brightened by the largest light ``k`` of the vertices that use it (texels in linear
light times ``k``, clamped to 1, encoded again) and its vertices' light divided by ``k``:
the product is the render's exactly wherever a texel times ``k`` stays within 1, and darker
by the clamp elsewhere (``k`` <= 1: the atlas is written as it came, unchanged). The report
measures both approximations where ``render`` shades: at every vertex (the textured
fragment's equation through both paths at the vertex's own texel) and at every face centre
(``render`` interpolates an untextured face's sRGB colours, a viewer its linear ones).

``day_mean``: every vertex's light averaged over the day's lapse entries (each at its own
automatic exposure, as the time-lapse shows it), linear, in place of one time's.
"""

import time

import numpy as np

from meshprep.core.texture import SRGB_TO_LINEAR, Texture, sample
from meshprep.runtime.evaluate import srgb

#: the extension that tells a viewer to show the base colour unlit
UNLIT = "KHR_materials_unlit"


def vertex_light(package, c):
    """Per buffer, (n, 3) float64: the exposed linear light ``render`` computes at constants
    ``c`` (:func:`meshprep.runtime.raster.vertex_light`) — for an untextured buffer the
    displayed colour in [0, 1] (albedo included, clamped), for a textured one the light the
    atlas is multiplied by (not clamped)."""
    from meshprep.runtime.raster import vertex_light as light_of

    out = []
    for b in package.buffers:
        x = light_of(b, c)
        out.append(x if b.get("texture") is not None else np.clip(x * np.asarray(b["albedo"], np.float64), 0.0, 1.0))
    return out


def day_light(package, progress=None):
    """:func:`vertex_light` averaged over every lapse entry (each at its automatic exposure)."""
    from meshprep.infra.progress import Silent

    progress = progress or Silent()
    n = len(package.lapse["entries"])
    total = None
    with progress.task("lapse entries", total=n) as advance:
        for i in range(n):
            light = vertex_light(package, package.constants(i))
            total = light if total is None else [t + x for t, x in zip(total, light)]
            advance()
    return [t / n for t in total]


def brightened(texture, k):
    """``texture`` with its texels' linear values times ``k`` (clamped to 1, encoded as 8-bit
    sRGB again); the texture itself where ``k`` <= 1. Returns (texture, share of texels the
    clamp changed)."""
    if k <= 1.0:
        return texture, 0.0
    lin = SRGB_TO_LINEAR[texture.image].astype(np.float64) * k
    clipped = float(np.mean(np.any(lin > 1.0, axis=-1)))
    image = np.round(srgb(np.clip(lin, 0.0, 1.0)) * 255.0).astype(np.uint8)
    return Texture(name=f"{texture.name} (x{k:.3g})", image=image, factor=texture.factor, metallic=texture.metallic,
                   roughness=texture.roughness), clipped


def export_meshes(package, lights):
    """glTF meshes for :func:`meshprep.formats.gltf.write_glb` (``unlit``) from the package and
    its per-buffer ``lights`` (:func:`vertex_light`), and the figures of what was approximated."""
    textures, peaks = {}, {}  # id -> the texture, and the largest light of the vertices that use it
    for b, light in zip(package.buffers, lights):
        tex = b.get("texture")
        if tex is not None:
            textures[id(tex)] = tex
            peaks[id(tex)] = max(peaks.get(id(tex), 0.0), float(light.max()) if len(light) else 0.0)
    scaled, atlases = {}, []
    for key, tex in textures.items():
        k = max(1.0, peaks[key])
        new, clipped = brightened(tex, k)
        scaled[key] = (new, k)
        atlases.append({"name": str(tex.name), "scale": round(k, 4), "texels_clamped": round(clipped, 6),
                        "unchanged": new is tex})
    meshes, vertex_err, centre_err = [], [], []
    for b, light in zip(package.buffers, lights):
        tex = b.get("texture")
        attrs = {"POSITION": b["position"], "NORMAL": b["normal"]}
        if tex is not None:
            new, k = scaled[id(tex)]
            colour = np.clip(light / k, 0.0, 1.0)
            attrs["TEXCOORD_0"] = b["texcoord"]
            # the textured fragment at each vertex's own texel, through render's equation and the viewer's
            uv = np.stack([b["texcoord"][:, 0], 1.0 - b["texcoord"][:, 1]], axis=1)
            t0 = sample(tex, uv).astype(np.float64)  # the texel times the base-colour factor
            t1 = sample(new, uv).astype(np.float64)
            want = srgb(np.clip(light * t0, 0.0, 1.0))
            got = srgb(np.clip(colour.astype(np.float32) * t1, 0.0, 1.0))
            vertex_err.append(np.abs(want - got).mean(axis=1) * 255.0)
        else:
            colour = light
            shown = srgb(colour)
            tri = np.asarray(b["indices"], np.int64)
            if len(tri):  # a face centre: render's mean of sRGB colours, a viewer's sRGB of the linear mean
                want = shown[tri].mean(axis=1)
                got = srgb(colour[tri].mean(axis=1))
                centre_err.append(np.abs(want - got).mean(axis=1) * 255.0)
        attrs["COLOR_0"] = colour.astype(np.float32)
        meshes.append({"name": b["name"], "indices": b["indices"], "attributes": attrs,
                       "texture": scaled[id(tex)][0] if tex is not None else None})

    def figures(errs):
        if not errs:
            return None
        e = np.concatenate(errs)
        return {"mean_255": round(float(e.mean()), 4), "p99_255": round(float(np.percentile(e, 99)), 4),
                "max_255": round(float(e.max()), 4), "samples": int(len(e))}

    return meshes, {"atlases": atlases, "textured_vertex_error": figures(vertex_err),
                    "untextured_face_centre_error": figures(centre_err)}


def export_package(package, time_local=None, day_mean=False, stops=None, progress=None):
    """(glTF meshes, extras, report) for :func:`meshprep.formats.gltf.write_glb` (``unlit``):
    the package with the light of local time ``time_local`` ("HH:MM": the time ``render``
    draws for it, ``stops`` fixing the exposure) or, with ``day_mean``, the day's mean."""
    t0 = time.perf_counter()
    if day_mean:
        lights = day_light(package, progress)
        what = {"light": "day mean", "entries": len(package.lapse["entries"])}
    else:
        position = package.position_at(time_local)
        c = package.constants(position, stops=stops)
        lights = vertex_light(package, c)
        entry = package.lapse["entries"][int(position)]
        what = {"light": "time", "time": time_local, "entry": int(position), "time_local": entry["time_local"],
                "exposure_stops": round(float(c.stops), 4)}
    meshes, figures = export_meshes(package, lights)
    report = {"stage": "export", "input_triangles": package.triangles, "output_triangles": package.triangles,
              "buffers": len(package.buffers), **what, **figures, "extensions": [UNLIT],
              "seconds": round(time.perf_counter() - t0, 3)}
    return meshes, what, report

