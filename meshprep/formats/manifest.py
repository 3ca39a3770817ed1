"""The scene manifest, ``scene.toml``: load, validate, and give typed objects.

Every mistake raises :class:`~meshprep.infra.errors.ManifestError` naming the key and the
reason. Paths are relative to the manifest's folder.

    [site]   latitude_deg, longitude_deg, elevation_m, date, timezone (, name, crs)
    [model]  chunks (glob or list of globs), ground, filler (, units = "m")
    [room]   min, max, and one or more [[room.window]]: origin, u, v, pixels (, name)
    [sky]    probes (glob), mapping ("equirect" | "angular"), times (one per probe),
             model ("clear"), turbidity (2.5) — the whole section optional: without probes
             the day's light comes from the sun's ephemeris and the clear-sky model
    [lapse]  shadow_steps (92), sky_per_step (2), date (the day to show; default [site] date)
"""

import datetime as dt
import difflib
import glob as globlib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from meshprep.core import tolerance
from meshprep.core.room import RoomBox, Window, shaft
from meshprep.formats.meshio import UNITS, mesh_format
from meshprep.infra.errors import ManifestError

SCHEMA = {
    "site": {"name", "latitude_deg", "longitude_deg", "elevation_m", "date", "timezone", "crs"},
    "model": {"chunks", "ground", "filler", "units"},
    "room": {"min", "max", "window"},
    "room.window": {"name", "origin", "u", "v", "pixels"},
    "sky": {"probes", "mapping", "times", "model", "turbidity"},
    "lapse": {"shadow_steps", "sky_per_step", "date"},
}
REQUIRED = {"site": ["latitude_deg", "longitude_deg", "date", "timezone"], "model": ["chunks"],
            "room": ["min", "max", "window"], "room.window": ["origin", "u", "v"]}
MAPPINGS = ("equirect", "angular")
SKY_MODELS = ("clear",)
#: the turbidities Preetham's fits were made for (1999, section 3)
TURBIDITY_RANGE = (1.7, 10.0)
#: the seed system's shadow-mask layout: 4 float32 words of 23 bits
MAX_SHADOW_STEPS = 1024


@dataclass(frozen=True)
class Site:
    latitude_deg: float
    longitude_deg: float
    elevation_m: float
    date: dt.date
    timezone: str
    name: str = ""
    crs: str = ""  # the model's coordinate reference system, e.g. "EPSG:2100" (carried into baked.glb)

    @property
    def tz(self):
        return ZoneInfo(self.timezone)


@dataclass(frozen=True)
class Model:
    chunks: tuple  # of Path, sorted
    ground: Path | None
    filler: Path | None
    units: str = "m"


@dataclass(frozen=True)
class Sky:
    probes: tuple  # of Path, sorted by name
    mapping: str
    times: tuple  # of timezone-aware datetime, one per probe


@dataclass(frozen=True)
class ClearSky:
    """The physical sky model that fills the day where probes are missing."""

    model: str = "clear"
    turbidity: float = 2.5


@dataclass(frozen=True)
class Lapse:
    shadow_steps: int = 92
    sky_per_step: int = 2
    date: dt.date | None = None  # the day shown; None: the site's date (the probes' day)


@dataclass(frozen=True)
class Scene:
    path: Path
    site: Site
    model: Model
    room: RoomBox
    windows: tuple
    sky: Sky | None = None  # the probes; None where there are none
    lapse: Lapse = field(default_factory=Lapse)
    clear_sky: ClearSky = field(default_factory=ClearSky)

    @property
    def day(self):
        """The date the lapse table shows."""
        return self.lapse.date or self.site.date

    @property
    def root(self):
        return self.path.parent

    def shafts(self):
        """One :class:`~meshprep.core.room.Shaft` per window."""
        return [shaft(self.room, w) for w in self.windows]

    def check_model_bounds(self, bounds, name="the model"):
        """Raise ManifestError where the model's box ``bounds`` (2, 3) [m] does not fit the room.

        Catches wrong units (a model 1000 times too large or small for a room in metres)
        and windows through which none of the model can be seen.
        """
        extent = float(np.max(np.asarray(bounds[1]) - np.asarray(bounds[0])))
        if extent > 5e4:
            raise ManifestError(self.path, "model.units", f"{name} spans {extent:,.0f} m: wrong units? "
                                f"(units = {self.model.units!r}; a model in mm needs units = \"mm\")")
        if extent < 0.05:
            raise ManifestError(self.path, "model.units", f"{name} spans only {extent:.4g} m: wrong units? "
                                f"(units = {self.model.units!r}; a model in km needs units = \"km\")")
        self.check_windows_face(bounds)

    def check_windows_face(self, bounds):
        """Raise ManifestError for a window through which nothing of ``bounds`` can be seen.

        ``bounds`` (2, 3) [m]: the model's box. A window faces the scene when some corner
        of that box lies beyond the window plane (on the side opposite the room).
        """
        corners = RoomBox(np.asarray(bounds[0]), np.asarray(bounds[1])).corners()
        for i, w in enumerate(self.windows):
            beyond = (corners - w.center) @ (-w.normal)
            if not np.any(beyond > 0):
                raise ManifestError(self.path, f"room.window[{i}]",
                                    f"window {w.name!r} faces away from the scene: the whole model "
                                    "lies on the room side of it (check origin, u and v)")


def _unknown(path, where, keys, allowed):
    for key in keys:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known keys: {', '.join(sorted(allowed))})"
            name = f"{where}.{key}" if where else key
            raise ManifestError(path, name, f"unknown key{hint}")


def _number(path, key, value, lo=-math.inf, hi=math.inf):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ManifestError(path, key, f"must be a number, got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise ManifestError(path, key, f"must be within [{lo}, {hi}], got {value!r}")
    return float(value)


def _vec3(path, key, value):
    if not isinstance(value, list) or len(value) != 3:
        raise ManifestError(path, key, f"must be a list of 3 numbers [x, y, z], got {value!r}")
    return np.array([_number(path, key, x) for x in value], dtype=np.float64)


def _int(path, key, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ManifestError(path, key, f"must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ManifestError(path, key, f"must be within {lo}..{hi}, got {value}")
    return value


def _files(path, key, patterns, root, meshes=True):
    """Expand one glob or a list of globs relative to ``root``; every glob must match."""
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not patterns or not all(isinstance(p, str) for p in patterns):
        raise ManifestError(path, key, f"must be a path or glob, or a list of them, got {patterns!r}")
    found = []
    for pattern in patterns:
        full = pattern if os.path.isabs(pattern) else str(root / pattern)
        matches = sorted(globlib.glob(full)) if globlib.has_magic(pattern) else [full]
        if globlib.has_magic(pattern) and not matches:
            raise ManifestError(path, key, f"glob {pattern!r} matches no file (relative to {root})")
        for m in matches:
            _readable(path, key, Path(m), meshes)
        found += [(Path(m), pattern) for m in matches]
    _once(path, key, found)
    return tuple(f for f, _ in found)


def _once(path, key, named):
    """Refuse a file named twice — by two globs, a list naming it twice, a symlink or a hard
    link to it: it would be read twice (a scan doubled, a probe counted as two)."""
    seen = {}
    for file, where in named:
        st = file.stat()
        ident = (st.st_dev, st.st_ino)
        if ident in seen:
            first, first_where = seen[ident]
            same = "" if first == file else f" (as {str(first)!r})"
            raise ManifestError(path, key, f"names {str(file)!r} twice{same}, by {first_where!r} and {where!r}; "
                                           "name each file once (it would be read twice)")
        seen[ident] = (file, where)


def _readable(path, key, file, mesh=True):
    from meshprep.infra.guard import not_a_file

    why = not_a_file(file)
    if why is not None:
        raise ManifestError(path, key, f"{str(file)!r} {why}")
    if not os.access(file, os.R_OK):
        raise ManifestError(path, key, f"file {str(file)!r} is not readable")
    if mesh and mesh_format(file) is None:
        raise ManifestError(path, key, f"{str(file)!r} is not a mesh format meshprep reads "
                                       "(OBJ, PLY, STL, OFF, glTF, CityJSON)")
    return file


def _parse_time(path, key, value, site):
    tz = site.tz
    if isinstance(value, dt.datetime):
        stamp = value
    elif isinstance(value, dt.time):
        stamp = dt.datetime.combine(site.date, value)
    elif isinstance(value, str):
        text = value.strip()
        try:
            if len(text) <= 8 and ":" in text:
                stamp = dt.datetime.combine(site.date, dt.time.fromisoformat(text))
            else:
                stamp = dt.datetime.fromisoformat(text)
        except ValueError:
            raise ManifestError(path, key, f"bad time {value!r}: use HH:MM[:SS] (local time on the site's date) "
                                           "or an ISO 8601 date-time") from None
    else:
        raise ManifestError(path, key, f"bad time {value!r}: use a string HH:MM[:SS] or an ISO 8601 date-time")
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=tz)
    if stamp.astimezone(tz).date() != site.date:
        raise ManifestError(path, key, f"time {value!r} is not on the site's date {site.date.isoformat()}")
    return stamp.astimezone(tz)


def _site(path, raw):
    lat = _number(path, "site.latitude_deg", raw["latitude_deg"], -90, 90)
    lon = _number(path, "site.longitude_deg", raw["longitude_deg"], -180, 180)
    elev = _number(path, "site.elevation_m", raw.get("elevation_m", 0.0), -500, 9000)
    date = raw["date"]
    if isinstance(date, dt.datetime):
        raise ManifestError(path, "site.date", f"must be a date (YYYY-MM-DD) without a time, got {date!r}")
    if isinstance(date, str):
        try:
            date = dt.date.fromisoformat(date)
        except ValueError:
            raise ManifestError(path, "site.date", f"bad date {raw['date']!r}: use YYYY-MM-DD") from None
    if not isinstance(date, dt.date):
        raise ManifestError(path, "site.date", f"bad date {date!r}: use YYYY-MM-DD")
    tzname = raw["timezone"]
    if not isinstance(tzname, str):
        raise ManifestError(path, "site.timezone", f"must be an IANA time zone name such as 'Europe/Athens', got {tzname!r}")
    try:
        ZoneInfo(tzname)
    except (ZoneInfoNotFoundError, ValueError):
        raise ManifestError(path, "site.timezone", f"unknown time zone {tzname!r}: use an IANA name such as 'Europe/Athens'") from None
    name = raw.get("name", "")
    if not isinstance(name, str):
        raise ManifestError(path, "site.name", f"must be a string, got {name!r}")
    crs = raw.get("crs", "")
    if not isinstance(crs, str):
        raise ManifestError(path, "site.crs", f"must be a string such as 'EPSG:2100', got {crs!r}")
    return Site(lat, lon, elev, date, tzname, name, crs)


def _window(path, i, raw, box):
    key = f"room.window[{i}]"
    if not isinstance(raw, dict):
        raise ManifestError(path, key, "each [[room.window]] must be a table")
    _unknown(path, key, raw, SCHEMA["room.window"])
    for k in REQUIRED["room.window"]:
        if k not in raw:
            raise ManifestError(path, f"{key}.{k}", "missing")
    origin = _vec3(path, f"{key}.origin", raw["origin"])
    u = _vec3(path, f"{key}.u", raw["u"])
    v = _vec3(path, f"{key}.v", raw["v"])
    pixels = raw.get("pixels", [1024, 768])
    if not isinstance(pixels, list) or len(pixels) != 2:
        raise ManifestError(path, f"{key}.pixels", f"must be [width, height], got {pixels!r}")
    pixels = tuple(_int(path, f"{key}.pixels", p, 1, 32768) for p in pixels)
    from meshprep.infra.claims import max_pixels

    if pixels[0] * pixels[1] > max_pixels():
        raise ManifestError(path, f"{key}.pixels", f"{pixels[0]} x {pixels[1]} is more than the limit of "
                            f"{max_pixels():,} pixels (set MESHPREP_MAX_PIXELS to raise it)")
    name = raw.get("name", f"window{i}")
    if not isinstance(name, str):
        raise ManifestError(path, f"{key}.name", f"must be a string, got {name!r}")
    lu, lv = np.linalg.norm(u), np.linalg.norm(v)
    area = float(np.linalg.norm(np.cross(u, v)))
    if lu == 0 or lv == 0 or area <= tolerance.AREA_WINDOW * max(lu, lv, 1e-30) ** 2:
        raise ManifestError(path, key, f"window {name!r} has zero area: u and v must be non-zero and not parallel")
    if abs(float(u @ v)) > tolerance.PERPENDICULAR * lu * lv:
        raise ManifestError(path, key, f"window {name!r} is not a rectangle: u and v must be perpendicular "
                                       f"(angle {math.degrees(math.acos(np.clip(u @ v / (lu * lv), -1, 1))):.2f}°)")
    w = Window(origin, u, v, pixels, name)
    if float((box.center - w.center) @ w.normal) <= 0:
        raise ManifestError(path, key, f"window {name!r} faces away from the scene: u × v must point back into "
                                       "the room (origin is the lower-left corner seen from inside; swap the "
                                       "direction of u)")
    return w


def load_scene(path):
    """Read and validate ``scene.toml``; returns a :class:`Scene`."""
    path = Path(path)
    if not path.exists():
        raise ManifestError(path, None, "no such manifest file")
    if not path.is_file():
        raise ManifestError(path, None, "not a file")
    if mesh_format(path) not in (None, "CityJSON"):
        raise ManifestError(path, None, f"is a mesh ({mesh_format(path)}), not a scene manifest: write one around it "
                            f"with `meshprep init {path} --site LAT,LON -o SCENE_DIR`, then give SCENE_DIR/scene.toml")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(path, None, f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(path, None, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ManifestError(path, None, "arrays or tables nested too deeply to read (a manifest needs a few "
                            "levels)") from None
    return parse_scene(raw, path)


def parse_scene(raw, path):
    """Validate a manifest already parsed into a dict; ``path`` anchors relative paths."""
    path = Path(path)
    root = path.parent
    _unknown(path, "", raw, {"site", "model", "room", "sky", "lapse"})
    for section in ("site", "model", "room"):
        if section not in raw:
            raise ManifestError(path, section, "missing section")
    for section in ("site", "model", "room", "sky", "lapse"):
        if section in raw:
            if not isinstance(raw[section], dict):
                raise ManifestError(path, section, "must be a table")
            _unknown(path, section, raw[section], SCHEMA[section])
            for key in REQUIRED.get(section, []):
                if key not in raw[section]:
                    raise ManifestError(path, f"{section}.{key}", "missing")

    site = _site(path, raw["site"])

    m = raw["model"]
    units = m.get("units", "m")
    if units not in UNITS:
        raise ManifestError(path, "model.units", f"unknown unit {units!r}; use one of {', '.join(UNITS)}")
    chunks = _files(path, "model.chunks", m["chunks"], root)
    ground = filler = None
    for key in ("ground", "filler"):
        if key in m:
            if not isinstance(m[key], str):
                raise ManifestError(path, f"model.{key}", f"must be a path, got {m[key]!r}")
            f = Path(m[key]) if os.path.isabs(m[key]) else root / m[key]
            _readable(path, f"model.{key}", f)
            ground, filler = (f, filler) if key == "ground" else (ground, f)
    _once(path, "model", [(c, "model.chunks") for c in chunks] + [(f, f"model.{k}") for k, f in
                                                                 (("ground", ground), ("filler", filler)) if f])
    model = Model(chunks, ground, filler, units)

    r = raw["room"]
    lo, hi = _vec3(path, "room.min", r["min"]), _vec3(path, "room.max", r["max"])
    if np.any(lo > hi):
        axis = "xyz"[int(np.flatnonzero(lo > hi)[0])]
        raise ManifestError(path, "room", f"box min > max on the {axis} axis (min={lo.tolist()}, max={hi.tolist()})")
    if np.any(lo == hi):
        raise ManifestError(path, "room", f"box has zero volume (min={lo.tolist()}, max={hi.tolist()})")
    box = RoomBox(lo, hi)
    wins = r["window"]
    if isinstance(wins, dict):
        wins = [wins]
    if not isinstance(wins, list) or not wins:
        raise ManifestError(path, "room.window", "give at least one [[room.window]] table")
    windows = tuple(_window(path, i, w, box) for i, w in enumerate(wins))
    names = [w.name for w in windows]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise ManifestError(path, f"room.window[{i}].name", f"{name!r} names window {names.index(name)} too; give "
                                "each window a name of its own (`render --window NAME` picks one by it)")

    sky = None
    clear = ClearSky()
    if "sky" in raw:
        s = raw["sky"]
        model_name = s.get("model", "clear")
        if model_name not in SKY_MODELS:
            raise ManifestError(path, "sky.model", f"must be one of {', '.join(SKY_MODELS)}, got {model_name!r}")
        lo, hi = TURBIDITY_RANGE
        clear = ClearSky(model_name, _number(path, "sky.turbidity", s.get("turbidity", 2.5), lo, hi))
        if "probes" not in s and ("mapping" in s or "times" in s):
            raise ManifestError(path, "sky.probes", "missing (mapping and times describe probes)")
    if "sky" in raw and "probes" in raw["sky"]:
        s = raw["sky"]
        probes = tuple(sorted(_files(path, "sky.probes", s["probes"], root, meshes=False)))
        mapping = s.get("mapping", "equirect")
        if mapping not in MAPPINGS:
            close = difflib.get_close_matches(str(mapping), MAPPINGS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ManifestError(path, "sky.mapping", f"must be one of {', '.join(MAPPINGS)}, got {mapping!r}{hint}")
        times = s.get("times")
        if not isinstance(times, list):
            raise ManifestError(path, "sky.times", "missing: give a list with one local time per probe image")
        if len(times) != len(probes):
            raise ManifestError(path, "sky.times", f"has {len(times)} times for {len(probes)} probe images; give one per image")
        stamps = tuple(_parse_time(path, f"sky.times[{i}]", t, site) for i, t in enumerate(times))
        if any(b <= a for a, b in zip(stamps, stamps[1:])):
            raise ManifestError(path, "sky.times", "must increase (probes are sorted by file name)")
        sky = Sky(probes, mapping, stamps)

    lapse = Lapse()
    if "lapse" in raw:
        l = raw["lapse"]
        day = l.get("date")
        if day is not None and not (isinstance(day, dt.date) and not isinstance(day, dt.datetime)):
            try:
                day = dt.date.fromisoformat(str(day))
            except ValueError:
                raise ManifestError(path, "lapse.date", f"bad date {day!r}: use YYYY-MM-DD") from None
        lapse = Lapse(_int(path, "lapse.shadow_steps", l.get("shadow_steps", 92), 1, MAX_SHADOW_STEPS),
                      _int(path, "lapse.sky_per_step", l.get("sky_per_step", 2), 1, 64), day)
    return Scene(path, site, model, box, windows, sky, lapse, clear)
