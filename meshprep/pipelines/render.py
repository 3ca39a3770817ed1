"""``meshprep render``, ``timelapse`` and ``view``: the baked package through the windows."""

import os
import time
from pathlib import Path

import numpy as np

from meshprep.atomic import atomic_path
from meshprep.errors import InputError
from meshprep.manifest import load_scene
from meshprep.shading.evaluate import step_constants
from meshprep.shading.navigator import parse_hhmm
from meshprep.shading.runtime import BakedPackage, Renderer, stereo_eyes


def parse_eye(text):
    """"X,Y,Z" -> (3,) float64."""
    try:
        xyz = np.array([float(p) for p in str(text).split(",")], np.float64)
    except ValueError:
        xyz = None
    if xyz is None or xyz.shape != (3,) or not np.isfinite(xyz).all():
        raise InputError(f"--eye {text!r}: give the eye position as X,Y,Z in metres, e.g. --eye -55,52,1.6")
    return xyz


def parse_size(text):
    try:
        w, h = (int(p) for p in str(text).lower().split("x"))
        if w < 16 or h < 16 or w > 8192 or h > 8192:
            raise ValueError
    except ValueError:
        raise InputError(f"--size {text!r}: give WIDTHxHEIGHT in pixels (16 to 8192), e.g. 1024x768") from None
    return w, h


class SkyImages:
    """The scene's probes by lapse entry, decoded once each (equirect only: the dome)."""

    def __init__(self, scene):
        self.scene = scene
        self.cache = {}

    def __call__(self, entry):
        sky = self.scene.sky
        if sky is None or sky.mapping != "equirect":
            return None
        k = int(entry.get("sky_image_index", -1))
        if not 0 <= k < len(sky.probes):
            return None
        if k not in self.cache:
            from meshprep.shading.probes import read_probe

            self.cache = {k: read_probe(sky.probes[k])}  # one at a time: a day of probes is large
        return self.cache[k]


def _windows(scene, name):
    if name is None:
        return list(scene.windows)
    chosen = [w for w in scene.windows if w.name == name]
    if not chosen:
        raise InputError(f"--window {name!r}: the scene has windows {', '.join(w.name for w in scene.windows)}")
    return chosen


def _check_eye(scene, windows, eye):
    for w in windows:
        if float((np.asarray(w.origin) - eye) @ w.normal) >= 0:
            raise InputError(f"eye {eye.tolist()} is not on the room side of window {w.name!r}; "
                             f"the room box is {scene.room.min.tolist()} .. {scene.room.max.tolist()}")


def compose(renderer, windows, eye, c, sky, stereo=False, separation=0.064):
    """One frame: every window side by side; each a left | right pair when ``stereo``."""
    views = []
    for w in windows:
        if stereo:
            for e in stereo_eyes(w, eye, separation):
                views.append(renderer.frame(w, e, c, sky))
        else:
            views.append(renderer.frame(w, eye, c, sky))
    gap = np.full((views[0].shape[0], 4, 3), 255, np.uint8)
    parts = []
    for k, v in enumerate(views):
        parts += ([gap] if k else []) + [v]
    return np.concatenate(parts, axis=1)


def render_stage(outdir, scene_path, hhmm, out, exposure=None, eye=None, stereo=False, separation=0.064,
                 window=None, size=None):
    t0 = time.perf_counter()
    if Path(out).suffix.lower() != ".png":
        raise InputError(f"{out}: the frame is written as PNG; give -o FRAME.png")
    parse_hhmm(hhmm, "--time")
    eye = None if eye is None else parse_eye(eye)
    size = None if size is None else parse_size(size)
    scene = load_scene(scene_path)
    windows = _windows(scene, window)
    eye = scene.room.center if eye is None else eye
    _check_eye(scene, windows, eye)
    size = tuple(windows[0].pixels) if size is None else size
    package = BakedPackage.load(outdir)
    k = package.entry_at(hhmm)
    entry = package.lapse["entries"][k]
    c = step_constants(entry, stops=exposure, index=k)
    renderer = Renderer(package, size)
    try:
        sky = SkyImages(scene)(entry)
        t = time.perf_counter()
        image = compose(renderer, windows, eye, c, sky, stereo, separation)
        seconds_frame = time.perf_counter() - t
    finally:
        renderer.release()
    import imagecodecs

    with atomic_path(out) as tmp:
        Path(tmp).write_bytes(imagecodecs.png_encode(image))
    return {"stage": "render", "input_triangles": package.triangles, "output_triangles": package.triangles,
            "entry": k, "time_local": entry["time_local"], "shadow_step": entry["shadow_step"],
            "exposure_stops": c.stops, "eye_m": eye.tolist(), "stereo": bool(stereo),
            "windows": [w.name for w in windows], "size": list(size), "image": list(image.shape[:2][::-1]),
            "sky_dome": sky is not None, "frame_seconds": round(seconds_frame, 4),
            "seconds": round(time.perf_counter() - t0, 3), "output": str(out)}


def write_video(path, frames, fps):
    """Frames (uint8 (H, W, 3), one size) to .mp4 (H.264 through imageio-ffmpeg's ffmpeg) or
    .gif (Pillow), atomically."""
    suffix = Path(path).suffix.lower()
    with atomic_path(path) as tmp:
        if suffix == ".gif":
            from PIL import Image

            images = [Image.fromarray(f) for f in frames]
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps),
                           loop=0)
        else:
            import imageio_ffmpeg

            h, w = frames[0].shape[:2]
            even = [f[: h - h % 2, : w - w % 2] for f in frames]  # yuv420p wants even sizes
            writer = imageio_ffmpeg.write_frames(str(tmp), (w - w % 2, h - h % 2), fps=fps, codec="libx264",
                                                 pix_fmt_out="yuv420p", macro_block_size=1,
                                                 output_params=["-f", "mp4"], ffmpeg_log_level="error")
            writer.send(None)
            for f in even:
                writer.send(np.ascontiguousarray(f))
            writer.close()


def timelapse_stage(outdir, scene_path, out, fps=30, size="512x384", window=None, eye=None, exposure=None,
                    every=1, heads=None, stereo=False, separation=0.064, progress=None):
    """The whole day through every window (or one), one frame per lapse entry (every
    ``every``-th); the eye from ``eye``, or per frame from ``heads`` (an x y z per line)."""
    from meshprep.progress import Silent

    progress = progress or Silent()
    t0 = time.perf_counter()
    if Path(out).suffix.lower() not in (".mp4", ".gif"):
        raise InputError(f"{out}: give -o DAY.mp4 or DAY.gif")
    if fps <= 0 or every < 1:
        raise InputError(f"--fps must be > 0 and --every >= 1, got {fps} and {every}")
    size = parse_size(size)
    eye = None if eye is None else parse_eye(eye)
    scene = load_scene(scene_path)
    windows = _windows(scene, window)
    eye = scene.room.center if eye is None else eye
    package = BakedPackage.load(outdir)
    head_track = None
    if heads is not None:
        from meshprep.shading.runtime import read_head_positions

        if str(heads) == "-":
            import sys

            head_track = list(read_head_positions(sys.stdin))
        else:
            if not Path(heads).is_file():
                raise InputError(f"--heads {heads}: no such file")
            with open(heads) as fh:
                head_track = list(read_head_positions(fh))
        if not head_track:
            raise InputError(f"--heads {heads}: no positions")
    indices = list(range(0, len(package.lapse["entries"]), every))
    renderer = Renderer(package, size)
    skies = SkyImages(scene)
    frames, render_s = [], 0.0
    try:
        with progress.task("time-lapse frames", total=len(indices)) as advance:
            for n, k in enumerate(indices):
                entry = package.lapse["entries"][k]
                c = step_constants(entry, stops=exposure, index=k)
                e = head_track[n % len(head_track)] if head_track else eye
                _check_eye(scene, windows, e)
                sky = skies(entry)
                t = time.perf_counter()
                frames.append(compose(renderer, windows, e, c, sky, stereo, separation))
                render_s += time.perf_counter() - t
                advance()
    finally:
        renderer.release()
    t = time.perf_counter()
    write_video(out, frames, fps)
    encode_s = time.perf_counter() - t
    views = len(windows) * (2 if stereo else 1)
    return {"stage": "timelapse", "input_triangles": package.triangles, "output_triangles": package.triangles,
            "frames": len(frames), "views_per_frame": views, "size": list(size),
            "frames_per_second": round(len(frames) / max(render_s, 1e-9), 2),
            "views_per_second": round(len(frames) * views / max(render_s, 1e-9), 2),
            "render_seconds": round(render_s, 3), "encode_seconds": round(encode_s, 3),
            "gl_renderer": _gl_renderer(), "seconds": round(time.perf_counter() - t0, 3), "output": str(out)}


def _gl_renderer():
    try:
        import moderngl

        ctx = moderngl.create_standalone_context(backend="egl")
        name = ctx.info.get("GL_RENDERER", "")
        ctx.release()
        return name
    except Exception:  # the figure is informative only
        return ""


def view_stage(outdir, scene_path):
    """An interactive pyvista window: the baked model, shaded on the CPU per vertex for the
    current entry, with a time slider, play/pause (space) and exposure (+/-)."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("meshprep view needs a display (no DISPLAY or WAYLAND_DISPLAY is set); headless, use "
                         "`meshprep render` or `meshprep timelapse`")
    import pyvista as pv

    from meshprep.shading.evaluate import evaluate
    from meshprep.shading.navigator import TimeLapseNavigator

    scene = load_scene(scene_path)
    package = BakedPackage.load(outdir)
    nav = TimeLapseNavigator(package.lapse)
    A = package.concatenated()
    k_sh = len(package.lapse["entries"][0]["sky_sh_rgb"])
    T = np.ascontiguousarray(A["transfer"][:, :k_sh])
    offsets = np.cumsum([0] + [len(b["position"]) for b in package.buffers[:-1]])
    faces = np.concatenate([b["indices"] + o for b, o in zip(package.buffers, offsets)])
    poly = pv.PolyData(A["position"].astype(np.float64), np.hstack([np.full((len(faces), 1), 3), faces]).ravel())
    colours = np.empty((len(A["position"]), 3), np.float32)

    def shade():
        evaluate(A["albedo"], A["normal"], A["mask"], T, nav.constants(), colours)
        poly.point_data["rgb"] = (colours * 255 + 0.5).astype(np.uint8)

    shade()
    plotter = pv.Plotter(title="meshprep view")
    plotter.add_mesh(poly, scalars="rgb", rgb=True)
    plotter.camera.position = tuple(scene.room.center)
    plotter.camera.focal_point = tuple(scene.windows[0].center)
    label = plotter.add_text(nav.entry["time_local"], font_size=10)

    def set_index(value):
        nav.jump(package.lapse["entries"][int(value)]["time_local"].split("T")[1][:5])
        shade()
        label.SetText(2, f"{nav.entry['time_local']}  exposure {nav.stops:+.2f} stops")

    plotter.add_slider_widget(set_index, [0, nav.n - 1], value=0, title="lapse entry", fmt="%.0f")
    plotter.add_key_event("space", nav.toggle)
    plotter.add_key_event("plus", lambda: (nav.nudge_exposure(0.5), shade()))
    plotter.add_key_event("minus", lambda: (nav.nudge_exposure(-0.5), shade()))

    def tick(_step):
        if nav.playing:
            shade()
            label.SetText(2, f"{nav.entry['time_local']}  exposure {nav.stops:+.2f} stops")

    plotter.add_timer_event(max_steps=10**9, duration=100, callback=tick)
    plotter.show()
    return {"stage": "view", "input_triangles": package.triangles, "output_triangles": package.triangles,
            "seconds": 0.0}
