"""How the shadows move through a played-back day: the seed's per-step mask, continuous
shadows (``bake --continuous-shadows``) and a ray-traced reference, frame by frame.

    python bench/bench_shadows.py --scene DIR --run DIR [--frames 900] [--size 320x240]
                                  [--threshold 8] [--out bench_shadows.json] [--picture PNG]

``--run`` is a ``meshprep run --continuous-shadows`` output folder of the scene (its
``bake/`` package, ``split/filler_split.ply``). The day is played as the viewer plays it: 30
seconds at 30 frames/s by default (900 frames), each frame at its own position between the
lapse entries. Three per-vertex shadings of the runtime mesh, the same rasteriser, the same
sun, sky and exposure (blended between entries, as the continuous runtime draws them):

- **mask**: the seed's runtime — each frame drawn at its entry (the sun, the sky and the
  shadow bit of the entry below the frame's position), so the shadows jump at the steps;
- **continuous**: the package's change times (:mod:`meshprep.bake.shadowtimes`);
- **reference**: every vertex's shadow ray cast at the frame's own sun direction against the
  full-resolution occluders (the chunks, the ground, the repaired filler) — the exact
  per-vertex shadow at that instant.

Per frame: the pixels that change from the previous frame by more than ``--threshold``/255 in
some channel; the excess of each shading over the reference's change, as a share of the
window's pixels (asked for: continuous <= reference + 1 %); and the share of model pixels
that differ from the reference by more than the threshold. A picture plots the changes per
frame. The reference is ray-traced per vertex, not path-traced per pixel: it isolates the
shadows' motion.

``--mitsuba-pairs K`` adds the path tracer's change at K pairs of consecutive frames (half of
them across a shadow step, where the seed's runtime jumps): the sun's direct light alone,
Mitsuba 3's ``direct`` integrator against the same term per vertex (the seed's mask at the
frame's entry, and continuous shadows), through the window from an eye on its axis (a
pinhole camera that Mitsuba reproduces), the same sampler seed for both frames of a pair so
that its noise does not count as change, meshprep's pictures box-filtered from 4 x 4 samples a
pixel as Mitsuba's film filters its samples.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _common import scene_folder

VERTEX = """
#version 330
uniform mat4 mvp;
in vec3 in_pos; in vec3 in_rgb;
out vec3 rgb;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); rgb = in_rgb; }
"""
FRAGMENT = """
#version 330
in vec3 rgb; out vec4 colour;
void main() { colour = vec4(rgb, 1.0); }
"""


class VertexColours:
    """The runtime's rasterisation of per-vertex display colours (interpolated, back faces
    culled), one context, the colours rewritten each frame."""

    def __init__(self, positions, faces, window, eye, size):
        import moderngl

        self.ctx = moderngl.create_standalone_context(backend="egl")
        self.size = size
        origin = 0.5 * (positions.min(axis=0) + positions.max(axis=0))
        self.prog = self.ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
        pos = self.ctx.buffer((positions - origin).astype("f4").tobytes())
        self.rgb = self.ctx.buffer(reserve=len(positions) * 12, dynamic=True)
        ibo = self.ctx.buffer(faces.astype("i4").tobytes())
        self.vao = self.ctx.vertex_array(self.prog, [(pos, "3f", "in_pos"), (self.rgb, "3f", "in_rgb")], ibo)
        P, V = window.off_axis_projection(np.asarray(eye, np.float64), near=0.05, far=20000.0)
        shift = np.eye(4)
        shift[:3, 3] = origin
        self.prog["mvp"].write((P @ V @ shift).T.astype("f4").tobytes())
        self.fbo = self.ctx.framebuffer(color_attachments=[self.ctx.texture(size, 4)],
                                        depth_attachment=self.ctx.depth_renderbuffer(size))

    def __call__(self, colours):
        import moderngl

        self.rgb.write(np.ascontiguousarray(colours, "f4").tobytes())
        self.fbo.use()
        self.ctx.viewport = (0, 0, *self.size)
        self.ctx.clear(0.0, 0.0, 0.0, 1.0)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self.ctx.front_face = "ccw"
        self.vao.render(moderngl.TRIANGLES)
        data = np.frombuffer(self.fbo.read(components=4), np.uint8).reshape(self.size[1], self.size[0], 4)
        return data[::-1, :, :3].copy()


def mitsuba_pairs(args, pkg, P, faces, albedo, normal, mask, times, window, size, positions):
    """The sun's direct term's change between consecutive frames: Mitsuba 3 against the
    seed's mask and continuous shadows (see the module's text)."""
    from validate_bake import mitsuba_render

    from meshprep.core.mesh import Mesh
    from meshprep.runtime.evaluate import display, shadow_state, step_constants

    entries = pkg.lapse["entries"]
    per = pkg.lapse["sky_per_step"]
    eye = window.center + 2.0 * window.normal
    k = 4
    mesh = Mesh(P, faces)
    big = VertexColours(P, faces, window, eye, (size[0] * k, size[1] * k))

    def ours(state, c):
        lin = albedo / np.pi * (state * np.clip(normal @ c.sun_direction, 0, None))[:, None] * c.sun_rgb[None]
        img = big(display(lin, c.stops).astype(np.float32)).astype(np.float64)
        return img.reshape(size[1], k, size[0], k, 3).mean(axis=(1, 3))

    def theirs(c, seed):
        lin = mitsuba_render(mesh, albedo.astype(np.float64), normal.astype(np.float64), eye, window, size, args.spp,
                             np.asarray(c.sun_direction, np.float64), np.asarray(c.sun_rgb, np.float64), None,
                             {"type": "direct"}, seed=seed)
        return 255.0 * display(lin, c.stops)

    # half the pairs across a step's boundary (where the mask jumps), half evenly over the day
    steps = positions / per
    across = np.flatnonzero(np.floor(steps[1:]) > np.floor(steps[:-1]))
    lit = [i for i in across if entries[min(int(positions[i]), len(entries) - 1)]["sun_elevation_deg"] > 5]
    n = args.mitsuba_pairs
    pick = sorted(set(np.array(lit)[np.linspace(0, len(lit) - 1, (n + 1) // 2).astype(int)].tolist()
                      + np.linspace(len(positions) * 0.1, len(positions) * 0.9, n // 2).astype(int).tolist()))
    rows = []
    for i in pick:
        counts = {}
        imgs = {"mask": [], "continuous": [], "mitsuba": []}
        for j, p in enumerate((positions[i], positions[i + 1])):
            c = pkg.constants(p)
            e = min(int(p), len(entries) - 1)
            cm = step_constants(entries[e], index=e)
            imgs["mask"].append(ours(shadow_state(mask, None, cm), cm))
            imgs["continuous"].append(ours(shadow_state(mask, times, c), c))
            imgs["mitsuba"].append(theirs(c, seed=i))
        for name, (a, b) in imgs.items():
            counts[name] = int((np.abs(a - b).max(axis=2) > args.threshold).sum())
        pixels = size[0] * size[1]
        rows.append({"frame": int(i), "across_step": bool(np.floor(steps[i + 1]) > np.floor(steps[i])),
                     "changed": counts,
                     "excess_over_mitsuba_pct": {m: round(100 * (counts[m] - counts["mitsuba"]) / pixels, 3)
                                                 for m in ("mask", "continuous")}})
        print(rows[-1], flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="the synthetic scene folder the run was made from")
    ap.add_argument("--run", required=True, help="a `meshprep run --continuous-shadows` output folder")
    ap.add_argument("--frames", type=int, default=900, help="frames over the day (30 s at 30 frames/s: 900)")
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--window", default=None, help="the window to look through (default: the first)")
    ap.add_argument("--threshold", type=int, default=8, help="a pixel changes by more than this /255")
    ap.add_argument("--out", default="bench_shadows.json")
    ap.add_argument("--picture", default=None, help="a PNG of the changed pixels per frame")
    ap.add_argument("--mitsuba-pairs", type=int, default=0, help="pairs of frames against Mitsuba 3's change")
    ap.add_argument("--spp", type=int, default=64, help="Mitsuba's samples a pixel")
    args = ap.parse_args(argv)

    import dataclasses

    from meshprep.core.rays import EmbreeRays
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.meshio import load_mesh
    from meshprep.pipelines.artefacts import load_scene_meshes
    from meshprep.runtime.evaluate import evaluate, step_constants
    from meshprep.runtime.renderer import BakedPackage

    folder = scene_folder(args.scene, "small")
    run = Path(args.run)
    scene = load_scene(folder / "scene.toml")
    pkg = BakedPackage.load(run / "bake")
    if not pkg.continuous:
        sys.exit(f"{run / 'bake'}: no _SHADOWTIME attribute; bake it with --continuous-shadows")
    bake_report = json.loads((run / "bake" / "report.json").read_text())
    offset = bake_report["ray_offset_m"]
    A = pkg.concatenated()
    times = pkg.times()
    offsets = np.cumsum([0] + [len(b["position"]) for b in pkg.buffers[:-1]])
    faces = np.concatenate([b["indices"] + o for b, o in zip(pkg.buffers, offsets)])
    P = np.concatenate([b["position"] for b in pkg.buffers]).astype(np.float64)
    N = A["normal"].astype(np.float64)
    albedo, normal, mask, transfer = A["albedo"], A["normal"], A["mask"], A["transfer"]
    chunks, ground, _ = load_scene_meshes(scene)
    filler = load_mesh(run / "split" / "filler_split.ply") if (run / "split" / "filler_split.ply").exists() else None
    rays = EmbreeRays([chunks, ground, filler])
    window = scene.windows[0] if args.window is None else next(w for w in scene.windows if w.name == args.window)
    size = tuple(int(x) for x in args.size.lower().split("x"))
    raster = VertexColours(P, faces, window, scene.room.center, size)
    entries = pkg.lapse["entries"]
    positions = np.linspace(0.0, len(entries) - 1.0, args.frames)
    base = P + offset * N
    names = ("mask", "continuous", "reference")
    changed = {k: [] for k in names}
    wrong = {k: [] for k in ("mask", "continuous")}
    previous = {}
    colours = np.empty((len(P), 3), np.float32)
    ones = np.zeros_like(mask)
    t0 = time.perf_counter()
    ray_s = 0.0
    for i, p in enumerate(positions):
        c = pkg.constants(p)
        k = min(int(p), len(entries) - 1)
        images = {"mask": raster(evaluate(albedo, normal, mask, transfer, step_constants(entries[k], index=k),
                                          colours)),
                  "continuous": raster(evaluate(albedo, normal, mask, transfer, c, colours, times=times))}
        L = np.asarray(c.sun_direction, np.float64)
        L /= np.linalg.norm(L)
        lit = np.zeros(len(P), bool)
        if L[2] > 0:
            face = np.flatnonzero(N @ L > 0)
            t = time.perf_counter()
            lit[face] = ~rays.occluded(base[face], np.broadcast_to(L, (len(face), 3)))
            ray_s += time.perf_counter() - t
        ones[:, 0] = lit  # the exact state as step 0's bit of a one-word mask
        exact = dataclasses.replace(c, word=0, divisor=1.0, subdivisions=0)
        images["reference"] = raster(evaluate(albedo, normal, ones, transfer, exact, colours))
        cover = images["reference"].max(axis=2) > 0
        for name in names:
            if i:
                changed[name].append(int((np.abs(images[name].astype(int) - previous[name]).max(axis=2)
                                          > args.threshold).sum()))
            previous[name] = images[name].astype(int)
        for name in wrong:
            d = np.abs(previous[name] - previous["reference"]).max(axis=2) > args.threshold
            wrong[name].append(float(d[cover].mean()) if cover.any() else 0.0)
    rays.close()
    pixels = size[0] * size[1]
    ref = np.array(changed["reference"])
    out = {"scene": str(folder), "run": str(run), "frames": args.frames, "size": list(size), "window": window.name,
           "threshold": args.threshold, "seconds": round(time.perf_counter() - t0, 1),
           "reference_ray_seconds": round(ray_s, 2), "vertices": int(len(P)), "triangles": int(len(faces)),
           "continuous_shadows": bake_report.get("continuous_shadows")}
    for name in names:
        ch = np.array(changed[name])
        row = {"changed_pixels_mean": round(float(ch.mean()), 2), "changed_pixels_max": int(ch.max()),
               "frames_changing": int((ch > 0).sum())}
        if name != "reference":
            excess = (ch - ref) / pixels
            row.update({"excess_over_reference_max_pct": round(100 * float(excess.max()), 3),
                        "frames_over_reference_plus_1pct": int((excess > 0.01).sum()),
                        "model_pixels_off_reference_mean_pct": round(100 * float(np.mean(wrong[name])), 3),
                        "model_pixels_off_reference_max_pct": round(100 * float(np.max(wrong[name])), 3)})
        out[name] = row
    if args.mitsuba_pairs:
        out["mitsuba_pairs"] = mitsuba_pairs(args, pkg, P, faces, albedo, normal, mask, times, window, size, positions)
    Path(args.out).write_text(json.dumps(out, indent=1))
    if args.picture:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(9, 3.2), dpi=110)
        for name, style in zip(names, ("-", "-", ":")):
            ax.plot(100 * np.array(changed[name]) / pixels, style, lw=0.8, label=name)
        ax.set_xlabel(f"frame ({args.frames} over the day)")
        ax.set_ylabel(f"pixels changed > {args.threshold}/255 [%]")
        ax.set_title("Pixels that change from one frame to the next")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.picture)
    print(json.dumps({k: out[k] for k in names}, indent=1))


if __name__ == "__main__":
    main()
