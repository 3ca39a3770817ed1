"""``meshprep init``: a scene manifest written around a user's scan, so that the first command
of a new project is one line rather than a hand-written ``scene.toml``.

From the scan files (one, several, or a glob) it works out, and writes, with a comment on
each choice:

- the **model**: the files (relative to the scene's folder), their units — given, or glTF's
  and CityJSON's metres, or for the other formats metres unless the scan spans more than
  :data:`MM_ABOVE` units (then millimetres, as scanners write them);
- the **site**: ``--site LAT,LON[,ELEV]``, ``--date`` (default today), the IANA time zone
  found from the site (timezonefinder, offline) unless given; no sky probes (the day's
  light comes from the sun's ephemeris and the clear-sky model; add ``[sky]`` for probes);
- the **room and its window**: the viewer's eye at ``--view-from`` looking at ``--look-at``,
  by default at the model's centre from the south (looking north, level), far enough that
  the model fills ``--fov`` degrees; the window (a virtual window or display wall) square
  to the view, halfway between the eye and the model's nearest point, as wide as the field
  of view there, at the aspect of ``--pixels``; the room box around the eye, a quarter of the
  window's distance each way, so that every eye in it stays behind the window.

The manifest is checked as every command checks it (the model beyond the window, its size
against the room, its units) before the folder is committed, with a picture of the
placement (``layout.png``) and ``init_report.json``.
"""

import datetime as dt
import glob as globlib
import math
import time
from pathlib import Path

import numpy as np

from meshprep.core.room import RoomBox
from meshprep.infra.errors import InputError

#: a scan in a format without units that spans more than this many units is taken to be in mm
MM_ABOVE = 1000.0
#: default horizontal field of view [deg]
FOV_DEG = 50.0
#: the window's distance from the eye, as a share of the eye's distance to the model's nearest point
WINDOW_SHARE = 0.5
#: the room box's half-size, as a share of the window's distance from the eye
ROOM_SHARE = 0.25
#: faces of the scan drawn in layout.png at most (a sample of each chunk)
PICTURE_FACES = 400_000


def parse_triple(text, what, n_min=3, n_max=3):
    """``"x,y,z"`` (or as many numbers as allowed) as floats; InputError naming ``what``."""
    try:
        values = [float(x) for x in str(text).replace(" ", "").split(",") if x != ""]
    except ValueError:
        values = []
    if not n_min <= len(values) <= n_max or not all(math.isfinite(v) for v in values):
        want = "X,Y,Z" if n_min == n_max == 3 else "LAT,LON[,ELEV]"
        raise InputError(f"{what} {text!r}: give {want} (numbers separated by commas)")
    return values


def scan_files(patterns):
    """The scan's files: each argument a file or a glob (quoted on the command line); a
    folder is refused with the glob to give instead."""
    from meshprep.formats.meshio import mesh_format

    found = []
    for pattern in patterns:
        p = Path(pattern)
        if globlib.has_magic(str(pattern)):
            matches = sorted(Path(m) for m in globlib.glob(str(pattern)))
            if not matches:
                raise InputError(f"{pattern}: the glob matches no file")
        elif p.is_dir():
            raise InputError(f"{p}: is a folder; give its chunk files, or a glob such as '{p}/*.ply' (quoted)")
        elif not p.exists():
            raise InputError(f"{p}: no such scan file")
        else:
            matches = [p]
        for m in matches:
            if mesh_format(m) is None:
                raise InputError(f"{m}: not a mesh file meshprep reads (PLY, OBJ, glTF/GLB, STL, OFF, CityJSON)")
        found += matches
    seen = {}
    for f in found:
        key = f.resolve()
        if key in seen:
            raise InputError(f"{f}: named twice (as {seen[key]}); name each file once")
        seen[key] = f
    if not found:
        raise InputError("give the scan: one or more mesh files, or a glob")
    return found


def detect_units(files, extent, given=None):
    """(units, why): the scan's units, given or detected from its format and size."""
    from meshprep.formats.meshio import UNITS, mesh_format

    if given is not None:
        if given not in UNITS:
            raise InputError(f"--units {given!r}: use one of {', '.join(UNITS)}")
        return given, "given"
    formats = {mesh_format(f) for f in files}
    if formats <= {"glTF", "CityJSON"}:
        return "m", f"{' and '.join(sorted(formats))} coordinates are metres by their specification"
    if extent > MM_ABOVE:
        return "mm", (f"the scan spans {extent:,.0f} units: taken as millimetres (a scan over {MM_ABOVE:,.0f} m across "
                      "is rare for a fixed view; give --units m if it is one)")
    return "m", f"the scan spans {extent:.4g} units: taken as metres (give --units mm, cm, ... if not)"


def find_timezone(lat, lon):
    """The IANA time zone at a site (timezonefinder's offline polygons; the nautical zone
    ``Etc/GMT±N`` at sea)."""
    from timezonefinder import TimezoneFinder

    name = TimezoneFinder().timezone_at(lat=lat, lng=lon)
    if name is None:
        offset = -round(lon / 15.0)
        name = "Etc/GMT" + (f"+{offset}" if offset > 0 else (f"{offset}" if offset < 0 else ""))
    return name


def place_view(lo, hi, view_from=None, look_at=None, fov_deg=FOV_DEG, pixels=(1024, 768)):
    """The eye, the window (origin, u, v) and the room box for a model within [lo, hi] [m].

    Returns a dict: ``eye``, ``look_at``, ``direction`` (unit), ``distance_m`` (eye to the
    point looked at), ``window`` (origin, u, v), ``room`` (min, max), ``how`` (a sentence)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    if not 1.0 <= fov_deg <= 150.0:
        raise InputError(f"--fov {fov_deg:g}: give a horizontal field of view between 1 and 150 degrees")
    half = math.radians(fov_deg) / 2
    fit = min(half, math.atan(math.tan(half) * pixels[1] / pixels[0]))  # the narrower of the two half-angles
    target = centre if look_at is None else np.asarray(look_at, np.float64)
    if view_from is None:
        distance = 1.1 * radius / math.sin(fit)  # the model's bounding sphere within the view, a margin around it
        eye = target + np.array([0.0, -distance, 0.0])
        looked_at = "the model's centre" if look_at is None else "the point looked at"
        how = f"from the south, level, {distance:.3g} m from {looked_at} (the model fills the {fov_deg:g}° field of view)"
    else:
        eye = np.asarray(view_from, np.float64)
        how = "from --view-from toward " + ("the model's centre" if look_at is None else "--look-at")
    axis = target - eye
    distance = float(np.linalg.norm(axis))
    if distance <= 0:
        raise InputError("--view-from and --look-at are one point: the viewer needs a direction to look")
    f = axis / distance
    up = np.array([0.0, 0.0, 1.0])
    if abs(float(f @ up)) > math.cos(math.radians(5)):
        raise InputError("the view looks straight up or down (within 5° of vertical): give --view-from and "
                         "--look-at that look across")
    right = np.cross(f, up)
    right /= np.linalg.norm(right)
    upv = np.cross(right, f)
    # the window between the eye and the model: halfway to the model's nearest point along the view
    nearest = float(((RoomBox(lo, hi).corners() - eye) @ f).min())
    if nearest <= 0:
        raise InputError(f"the viewer at {np.round(eye, 4).tolist()} stands inside or beside the model's box "
                         f"[{np.round(lo, 4).tolist()}, {np.round(hi, 4).tolist()}] along the view: give a "
                         "--view-from farther out")
    a = WINDOW_SHARE * nearest
    width = 2 * a * math.tan(half)
    height = width * pixels[1] / pixels[0]
    u, v = right * width, upv * height
    origin = eye + a * f - 0.5 * u - 0.5 * v  # the lower-left corner seen from inside
    h = ROOM_SHARE * a
    return {"eye": eye, "look_at": target, "direction": f, "distance_m": distance, "window_distance_m": a,
            "window": (origin, u, v), "room": (eye - h, eye + h), "how": how}


def _vec(a):
    return "[" + ", ".join(f"{float(x):.6g}" for x in a) + "]"


def _toml_string(text):
    """A TOML basic string (JSON's escapes are TOML's): quotes, backslashes and control
    characters in a file name stay the file name."""
    import json

    return json.dumps(str(text))


def manifest_text(files, folder, units, units_why, site, place, pixels, shadow_steps, name):
    """The scene.toml text, with a comment on each choice ``init`` made."""
    import os

    lat, lon, elev, date, tz, tz_why = site
    rel = [Path(os.path.relpath(Path(f).resolve(), Path(folder).resolve())).as_posix() for f in files]
    chunks = _toml_string(rel[0]) if len(rel) == 1 else "[" + ", ".join(_toml_string(r) for r in rel) + "]"
    origin, u, v = place["window"]
    lo, hi = place["room"]
    eye = place["eye"]
    return f"""# meshprep scene, written by `meshprep init` around {name}; every key: docs/formats.md.
# Edit it freely: `meshprep check scene.toml` says what is wrong, one line per mistake.

[site]                          # where the model stands: the sun's path comes from it
name = {_toml_string(name)}
latitude_deg = {lat:.6f}
longitude_deg = {lon:.6f}
elevation_m = {elev:.1f}
date = {date.isoformat()}               # the day shown
timezone = {_toml_string(tz)}{' ' * max(1, 22 - len(tz))}# {tz_why}

[model]
chunks = {chunks}
units = "{units}"                     # {units_why}
# ground = "ground.ply"         # optional: a ground or terrain mesh (shadowed and lit, not culled as the scan is)
# filler = "filler.ply"         # optional: CAD patches that fill the scan's holes (split repairs them)

# The viewer's eye: {_vec(eye)}, looking {place['how']}.
[room]                          # the box the viewers' eyes move in (metres, x east, y north, z up)
min = {_vec(lo)}
max = {_vec(hi)}

[[room.window]]                 # the virtual window (a display wall): lower-left corner seen from inside,
name = "view"                   # its width (u) and height (v); square to the view, {place['window_distance_m']:.3g} m from the eye
origin = {_vec(origin)}
u = {_vec(u)}
v = {_vec(v)}
pixels = [{pixels[0]}, {pixels[1]}]

# No [sky] section: the day's light comes from the sun's ephemeris and a clear-sky model.
# For a day of HDR sky probes add:  [sky]  probes = "sky/*.hdr"  mapping = "equirect"  times = [...]

[lapse]
shadow_steps = {shadow_steps}               # sun positions over the sunlit day
sky_per_step = 2
"""


def init_scene(scans, outdir, site, date=None, timezone=None, units=None, view_from=None, look_at=None,
               fov_deg=FOV_DEG, pixels=(1024, 768), shadow_steps=92, force=False, progress=None,
               report_path=None):
    """Write ``outdir/scene.toml`` (and ``layout.png``, ``init_report.json``) around the scan
    files ``scans``; returns the report. ``site``: (lat, lon) or (lat, lon, elevation)."""
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    from meshprep.formats.manifest import MAX_SHADOW_STEPS
    from meshprep.formats.meshio import UNITS, load_mesh
    from meshprep.infra.atomic import output_dir, write_text
    from meshprep.infra.guard import check_overlap
    from meshprep.infra.progress import Silent

    t0 = time.perf_counter()
    progress = progress or Silent()
    from meshprep.formats.meshio import companion_files

    files = scan_files(scans)
    out = Path(outdir)
    inputs = [("SCAN", f, False) for f in files] + [(f"a file {f.name} names", c, False) for f in files
                                                    for c in companion_files(f)]
    check_overlap([("-o", out, True), ("--report", report_path, False)], inputs)
    lat, lon = float(site[0]), float(site[1])
    elev = float(site[2]) if len(site) > 2 else 0.0
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise InputError(f"--site {lat:g},{lon:g}: latitude within -90..90 and longitude within -180..180")
    if timezone is None:
        tz, tz_why = find_timezone(lat, lon), "found from the site"
    else:
        try:
            ZoneInfo(timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise InputError(f"--timezone {timezone!r}: use an IANA name such as 'Europe/Athens'") from None
        tz, tz_why = timezone, "given"
    if date is None:
        date = dt.date.today()
    elif isinstance(date, str):
        try:
            date = dt.date.fromisoformat(date)
        except ValueError:
            raise InputError(f"--date {date!r}: use YYYY-MM-DD") from None
    if not 1 <= shadow_steps <= MAX_SHADOW_STEPS:
        raise InputError(f"--shadow-steps {shadow_steps}: between 1 and {MAX_SHADOW_STEPS}")

    # the scan's bounds, a file at a time (a scan of many chunks is never held whole: the picture
    # keeps a sample of each chunk's faces, PICTURE_FACES in all at most)
    lo, hi, faces = np.full(3, np.inf), np.full(3, -np.inf), 0
    sample = []
    share = PICTURE_FACES / max(1, len(files))
    rng = np.random.default_rng(0)
    with progress.task("reading the scan", total=len(files)) as advance:
        for f in files:
            mesh = load_mesh(f)
            lo, hi = np.minimum(lo, mesh.vertices.min(0)), np.maximum(hi, mesh.vertices.max(0))
            faces += mesh.n_faces
            keep = np.sort(rng.choice(mesh.n_faces, int(share), replace=False)) if mesh.n_faces > share else None
            sample.append(mesh if keep is None else _faces_of(mesh, keep))
            advance()
    extent = float(np.max(hi - lo))
    units, units_why = detect_units(files, extent, units)
    scale = UNITS[units]
    lo_m, hi_m = lo * scale, hi * scale
    place = place_view(lo_m, hi_m, view_from, look_at, fov_deg, pixels)
    name = files[0].stem if len(files) == 1 else f"{files[0].parent.name or files[0].stem} ({len(files)} files)"

    with output_dir(out, force, owner="init") as tmp:
        text = manifest_text(files, out, units, units_why, (lat, lon, elev, date, tz, tz_why), place, pixels,
                             shadow_steps, name)
        write_text(Path(tmp) / "scene.toml", text)
        # checked as every command checks it, from where it will be (its paths are relative to out)
        scene = _check_in_place(text, out, tmp)
        scene.check_model_bounds(np.array([lo_m, hi_m]))
        scene.check_windows_face(np.array([lo_m, hi_m]))
        picture = _layout_picture(Path(tmp) / "layout.png", scene, sample, scale)
        report = {"stage": "init", "output": str(out / "scene.toml"), "scan": [str(f) for f in files],
                  "triangles": int(faces), "units": units, "units_reason": units_why,
                  "bounds_m": [lo_m.tolist(), hi_m.tolist()],
                  "site": {"latitude_deg": lat, "longitude_deg": lon, "elevation_m": elev, "date": date.isoformat(),
                           "timezone": tz, "timezone_reason": tz_why},
                  "view": {"eye_m": place["eye"].tolist(), "look_at_m": place["look_at"].tolist(),
                           "distance_m": place["distance_m"], "window_distance_m": place["window_distance_m"],
                           "fov_deg": fov_deg, "how": place["how"]},
                  "window": {"origin": place["window"][0].tolist(), "u": place["window"][1].tolist(),
                             "v": place["window"][2].tolist(), "pixels": list(pixels)},
                  "room": {"min": place["room"][0].tolist(), "max": place["room"][1].tolist()},
                  "picture": str(out / "layout.png") if picture else None,
                  "seconds": round(time.perf_counter() - t0, 3)}
        import json

        write_text(Path(tmp) / "init_report.json", json.dumps(report, indent=2) + "\n")
    return report


def _check_in_place(text, out, tmp):
    """The manifest parsed as every command parses it. It is staged in ``tmp``, a sibling of
    ``out``, so its relative paths resolve as they will from ``out``; messages name ``out``."""
    import dataclasses
    import tomllib

    from meshprep.formats.manifest import parse_scene
    from meshprep.infra.errors import ManifestError

    try:
        scene = parse_scene(tomllib.loads(text), Path(tmp) / "scene.toml")
    except ManifestError as exc:
        raise ManifestError(Path(out) / "scene.toml", exc.key, exc.reason) from None
    return dataclasses.replace(scene, path=Path(out) / "scene.toml")


def _faces_of(mesh, keep):
    """The faces ``keep`` of ``mesh`` and the vertices they use, with their albedo."""
    from meshprep.core.mesh import Mesh

    used, faces = np.unique(mesh.faces[keep], return_inverse=True)
    albedo = mesh.albedo[used] if mesh.albedo is not None else None
    return Mesh(mesh.vertices[used], faces.reshape(-1, 3), albedo)


def _layout_picture(path, scene, meshes, scale):
    """The model (the sample of its faces read), the room box, the window and the view
    frustum, from above and behind the room (``layout.png``)."""
    from meshprep.core.mesh import Mesh, concatenate
    from meshprep.pipelines import pictures

    parts = [Mesh(m.vertices * scale, m.faces, m.albedo) for m in meshes]
    model = concatenate(parts) if len(parts) > 1 else parts[0]
    return pictures.layout_picture(path, scene, model)
