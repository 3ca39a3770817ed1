"""``meshprep render``, ``timelapse`` and ``view``: the baked package through the windows."""

import os
import time
from pathlib import Path

import numpy as np

from meshprep.core.clock import parse_hhmm
from meshprep.infra.errors import InputError
from meshprep.pipelines.artefacts import Frames, Video
from meshprep.runtime.dome import NoDome
from meshprep.runtime.renderer import Renderer, stereo_eyes, view_sizes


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
    """"WxH" -> (W, H); "W" -> (W, 0): W wide, the height from the window's aspect."""
    try:
        parts = [int(p) for p in str(text).lower().split("x")]
        w, h = (parts[0], 0) if len(parts) == 1 else parts
        if w < 16 or w > 8192 or h > 8192 or 0 < h < 16 or h < 0:
            raise ValueError
    except ValueError:
        raise InputError(f"--size {text!r}: give WIDTHxHEIGHT in pixels (16 to 8192), e.g. 1024x768, or WIDTH "
                         "alone (the height from the window's aspect)") from None
    return w, h


class SkyImages:
    """The dome's image per lapse entry: the scene's probe (equirect only), decoded once
    each; where the scene has no probes, the clear-sky model's image at the entry's sun
    (:func:`meshprep.sky.skymodel.clear_sky_image`, 512 x 256)."""

    def __init__(self, scene):
        self.scene = scene
        self.cache = {}

    def key(self, entry):
        """What names ``entry``'s image: entries with one key share one image."""
        if self.scene.sky is None:
            return ("model", entry["index"])
        return ("probe", int(entry.get("sky_image_index", -1)))

    def __call__(self, entry):
        sky = self.scene.sky
        if sky is None:
            key = ("model", entry["index"])
            if key not in self.cache:
                from meshprep.sky.skymodel import clear_sky_image

                image = clear_sky_image(entry["sun_direction_enu"], entry["sun_irradiance_rgb"], 512, 256,
                                        self.scene.clear_sky.turbidity)
                self.cache = {key: image.astype(np.float32)}
            return self.cache[key]
        if sky.mapping != "equirect":
            return None
        k = int(entry.get("sky_image_index", -1))
        if not 0 <= k < len(sky.probes):
            return None
        if k not in self.cache:
            from meshprep.formats.probes import read_probe

            self.cache = {k: read_probe(sky.probes[k])}  # one at a time: a day of probes is large
        return self.cache[k]


def view_of(package, scene):
    """The room and the windows to draw through: the scene's where one is given, else the
    package's own (``scene.json``, which bake writes)."""
    if scene is not None:
        return scene
    if package.scene is not None:
        return package.scene
    raise InputError(f"{package.folder}: this package keeps no scene (no scene.json: it was baked before packages "
                     "kept their room, windows and sky); give --scene SCENE.toml, or bake it again")


def dome_of(package, scene):
    """lapse entry -> the sky dome's image (or None): the package's own dome, else (a package
    baked before it kept one) the scene's probes, else no dome."""
    if package.scene is not None:
        return package.scene.dome()
    if scene is not None:
        return SkyImages(scene)
    return NoDome()


def dome_source(package, scene):
    """Where the dome comes from, for the report: "package", "scene" or None."""
    return "package" if package.scene is not None else ("scene" if scene is not None else None)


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


def compose(renderer, windows, eye, c, sky, stereo=False, separation=0.064, sizes=None):
    """One frame: every window side by side (each at its size in ``sizes``, default the
    renderer's); each a left | right pair when ``stereo``."""
    views = []
    sizes = sizes or [None] * len(windows)
    for w, size in zip(windows, sizes):
        if stereo:
            for e in stereo_eyes(w, eye, separation):
                views.append(renderer.frame(w, e, c, sky, size))
        else:
            views.append(renderer.frame(w, eye, c, sky, size))
    gap = np.full((views[0].shape[0], 4, 3), 255, np.uint8)
    parts = []
    for k, v in enumerate(views):
        parts += ([gap] if k else []) + [v]
    return np.concatenate(parts, axis=1)


def parse_times(text):
    """"HH:MM[,HH:MM...]" -> tuple of "HH:MM" (each checked)."""
    times = tuple(s.strip() for s in str(text).split(",") if s.strip())
    if not times:
        raise InputError(f"{text!r}: give local times as HH:MM, comma-separated")
    for s in times:
        parse_hhmm(s, "time")
    return times


def normal_times(times):
    """A sequence of "HH:MM" -> tuple (each checked)."""
    if isinstance(times, str) or not all(isinstance(s, str) for s in times):
        raise InputError(f"times {times!r}: give a list of local times as 'HH:MM'")
    return parse_times(",".join(times))


def normal_eye(eye):
    """A sequence of 3 numbers -> (3,) float64 (checked as --eye is)."""
    return parse_eye(",".join(str(float(x)) for x in np.asarray(eye, np.float64).reshape(-1)))


def normal_size(size):
    """(width, height) -> a checked pair (as --size is); height 0: from the window's aspect."""
    return parse_size("x".join(str(int(x)) for x in size) if int(size[1]) else str(int(size[0])))


def _view_setup(scene, params):
    """The windows, the eye (checked against them) and the view size of a render."""
    windows = _windows(scene, params["window"])
    eye = scene.room.center if params["eye"] is None else np.asarray(params["eye"], np.float64)
    _check_eye(scene, windows, eye)
    return windows, eye


def render_frames(package, skies, times, size, windows, eye, exposure=None, stereo=False, separation=0.064,
                  shadows="map"):
    """One frame per local time in ``times`` (the nearest lapse entry each), every window side
    by side, the sky dome from ``skies`` (:func:`dome_of`), the sun's shadow from the map or the
    bake (``shadows``, :class:`~meshprep.runtime.renderer.Renderer`); returns
    (:class:`~meshprep.pipelines.artefacts.Frames` labelled HHMM, a dict per frame)."""
    sizes = view_sizes(size, windows)
    renderer = Renderer(package, (max(w for w, _ in sizes), sizes[0][1]), shadows=shadows)
    images, rows = {}, []
    try:
        for hhmm in times:
            position = package.position_at(hhmm)  # the nearest entry; with continuous shadows the time itself
            k = int(position)
            entry = package.lapse["entries"][k]
            c = package.constants(position, stops=exposure)
            sky = skies(entry)
            t = time.perf_counter()
            image = compose(renderer, windows, eye, c, sky, stereo, separation, sizes)
            label = hhmm.replace(":", "")
            images[label] = image
            rows.append({"time": hhmm, "file": f"frame_{label}.png", "entry": k, "time_local": entry["time_local"],
                         "shadow_step": entry["shadow_step"], "exposure_stops": c.stops,
                         **({"step_position": round(c.step + c.fraction, 4)} if package.continuous else {}),
                         "image": list(image.shape[:2][::-1]), "sky_dome": sky is not None,
                         "frame_seconds": round(time.perf_counter() - t, 4)})
    finally:
        renderer.release()
    return Frames(images), rows


#: the day's video that ``meshprep run`` writes beside its frames: size per view, every
#: n-th lapse entry, frames per second
RUN_VIDEO = {"size": (256, 0), "every": 2, "fps": 30.0}


def render_stage(inputs, params, progress):
    """inputs: ``package`` (a baked package), ``scene``; outputs: ``frames`` (one per time
    in ``times``) and, with ``timelapse``, ``video`` (the day, :data:`RUN_VIDEO`)."""
    t0 = time.perf_counter()
    package, given = inputs["package"], inputs.get("scene")
    scene = view_of(package, given)
    windows, eye = _view_setup(scene, params)
    size = None if params["size"] is None else tuple(params["size"])
    sizes = view_sizes(size, windows)
    frames, rows = render_frames(package, dome_of(package, given), params["times"], size, windows, eye,
                                 params["exposure"], params["stereo"], params["eye_separation"], params["shadows"])
    report = {"stage": "render", "input_triangles": package.triangles, "output_triangles": package.triangles,
              "frames": rows, "eye_m": eye.tolist(), "stereo": bool(params["stereo"]),
              "windows": [w.name for w in windows], "size": list(sizes[0]), "shadows": params["shadows"],
              "view_sizes": [list(x) for x in sizes],
              "sky_dome": all(r["sky_dome"] for r in rows), "sky_dome_from": dome_source(package, given),
              "scene_from": "scene" if given is not None else "package"}
    video = None
    if params["timelapse"]:
        clip, stats = day_frames(package, scene, dome_of(package, given), RUN_VIDEO["size"], windows, eye,
                                 every=RUN_VIDEO["every"], progress=progress, shadows=params["shadows"])
        video = Video(clip, RUN_VIDEO["fps"])
        report["timelapse"] = {"file": "day.mp4", **stats}
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return {"frames": frames, "video": video}, report


def render_summary(r):
    frames = r["frames"]
    views = f"{len(r['windows'])} window(s){' in stereo' if r['stereo'] else ''}"
    if len(frames) == 1:
        f = frames[0]
        line = (f"{f['time_local']} (entry {f['entry']}, shadow step {f['shadow_step']}), {views}, exposure "
                f"{f['exposure_stops']:+.2f} stops, {f['frame_seconds'] * 1000:.0f} ms to draw")
    else:
        line = f"{len(frames)} frames ({', '.join(f['time'] for f in frames)}), {views}"
    t = r.get("timelapse")
    if t:
        line += f"; time-lapse {t['frames']} frames at {t['frames_per_second']:.1f} frames/s"
    return line


def day_frames(package, scene, skies, size, windows, eye, exposure=None, every=1, heads=None, stereo=False,
               separation=0.064, progress=None, shadows="map"):
    """The whole day through ``windows``, one frame per ``every``-th lapse entry; the eye
    fixed, or per frame from ``heads`` (a list of (3,) positions, cycled, each checked against
    ``scene``'s room), the sky dome from ``skies`` (:func:`dome_of`), the sun's shadow from the
    map or the bake (``shadows``). Returns (frames, figures)."""
    from meshprep.infra.progress import Silent

    progress = progress or Silent()
    indices = list(range(0, len(package.lapse["entries"]), every))
    sizes = view_sizes(size, windows)
    renderer = Renderer(package, (max(w for w, _ in sizes), sizes[0][1]), shadows=shadows)
    frames, render_s = [], 0.0
    try:
        with progress.task("time-lapse frames", total=len(indices)) as advance:
            for n, k in enumerate(indices):
                entry = package.lapse["entries"][k]
                c = package.constants(k, stops=exposure)
                e = heads[n % len(heads)] if heads else eye
                _check_eye(scene, windows, e)
                sky = skies(entry)
                t = time.perf_counter()
                frames.append(compose(renderer, windows, e, c, sky, stereo, separation, sizes))
                render_s += time.perf_counter() - t
                advance()
    finally:
        renderer.release()
    views = len(windows) * (2 if stereo else 1)
    return frames, {"frames": len(frames), "views_per_frame": views, "size": list(sizes[0]),
                    "frames_per_second": round(len(frames) / max(render_s, 1e-9), 2),
                    "views_per_second": round(len(frames) * views / max(render_s, 1e-9), 2),
                    "render_seconds": round(render_s, 3)}


def read_heads(heads):
    """Head positions from ``heads``: a file of ``x y z`` lines, or ``-`` for standard input."""
    from meshprep.runtime.renderer import read_head_positions

    if str(heads) == "-":
        import sys

        track = list(read_head_positions(sys.stdin))
    else:
        if not Path(heads).is_file():
            raise InputError(f"--heads {heads}: no such file")
        try:
            with open(heads, encoding="utf-8") as fh:
                track = list(read_head_positions(fh))
        except UnicodeDecodeError:
            raise InputError(f"--heads {heads}: not UTF-8 text (one 'x y z' line per frame)") from None
    if not track:
        raise InputError(f"--heads {heads}: no positions")
    return track


def timelapse_stage(inputs, params, progress):
    """inputs: ``package``, ``scene``; outputs: ``video`` (the whole day, one frame per
    ``every``-th lapse entry)."""
    t0 = time.perf_counter()
    package, given = inputs["package"], inputs.get("scene")
    scene = view_of(package, given)
    windows = _windows(scene, params["window"])
    eye = scene.room.center if params["eye"] is None else np.asarray(params["eye"], np.float64)
    heads = read_heads(params["heads"]) if params["heads"] is not None else None
    frames, stats = day_frames(package, scene, dome_of(package, given), tuple(params["size"]), windows, eye,
                               params["exposure"], params["every"], heads, params["stereo"], params["eye_separation"],
                               progress, params["shadows"])
    report = {"stage": "timelapse", "input_triangles": package.triangles, "output_triangles": package.triangles,
              **stats, "shadows": params["shadows"], "gl_renderer": _gl_renderer(),
              "seconds": round(time.perf_counter() - t0, 3)}
    return {"video": Video(frames, params["fps"])}, report


def timelapse_summary(r):
    return (f"{r['frames']} frames of {r['views_per_frame']} view(s) at {r['size'][0]}x{r['size'][1]}; rendered at "
            f"{r['frames_per_second']:.1f} frames/s ({r['views_per_second']:.1f} views/s, "
            f"{r['gl_renderer'] or 'OpenGL'})")


def _gl_renderer():
    try:
        import moderngl

        ctx = moderngl.create_standalone_context(backend="egl")
        name = ctx.info.get("GL_RENDERER", "")
        ctx.release()
        return name
    except Exception:  # the figure is informative only
        return ""


def need_display():
    """Refuse to start where there is no display to open a window on."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("meshprep view needs a display (no DISPLAY or WAYLAND_DISPLAY is set); headless, use "
                         "`meshprep render` or `meshprep timelapse`")


def view_stage(inputs, params, progress):
    """An interactive pyvista window on ``package`` (inputs: ``package``, ``scene``): the
    baked model, shaded on the CPU per vertex for the current entry, with a time slider,
    play/pause (space) and exposure (+/-). No outputs."""
    need_display()
    import pyvista as pv

    from meshprep.runtime.evaluate import evaluate
    from meshprep.runtime.navigator import TimeLapseNavigator

    package = inputs["package"]
    scene = view_of(package, inputs.get("scene"))
    nav = TimeLapseNavigator(package.lapse, continuous=package.continuous)
    A = package.concatenated()
    times = package.times()
    soft = package.soft_words()
    bounce = package.bounce_basis()
    T = A["transfer"]
    offsets = np.cumsum([0] + [len(b["position"]) for b in package.buffers[:-1]])
    faces = np.concatenate([b["indices"] + o for b, o in zip(package.buffers, offsets)])
    poly = pv.PolyData(A["position"].astype(np.float64), np.hstack([np.full((len(faces), 1), 3), faces]).ravel())
    colours = np.empty((len(A["position"]), 3), np.float32)

    def shade():
        evaluate(A["albedo"], A["normal"], A["mask"], T, nav.constants(), colours, times=times, soft=soft,
                 bounce=bounce)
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
    return {}, {"stage": "view", "input_triangles": package.triangles, "output_triangles": package.triangles,
                "seconds": 0.0}
