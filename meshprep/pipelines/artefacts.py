"""The artefacts that flow between stages, and one reader and one writer per kind.

A stage's :class:`~meshprep.pipelines.registry.Port` names a kind; whoever runs the stage
(the command line, ``meshprep run``) reads its inputs and writes its outputs through the
kind. ``save`` writes an artefact and returns it *as stored* — what ``load`` reads back from
the file (a mesh with float32 coordinates, 8-bit albedo) — and ``stored`` gives that form
without writing, so a stage downstream gets the same input whether the artefact comes from
the cache, from a fresh file or from memory.

Kinds: ``scene`` (scene.toml), ``mesh`` (PLY or OBJ), ``mesh64`` (a mesh whose PLY keeps float64
coordinates), ``meshes`` (several), ``lapse``
(lapse.json), ``path`` (a file the stage reads itself: one probe), ``probes`` (a scene's probe
files), ``sh`` (one probe's SH, JSON), ``buffers`` (a
folder of buffer OBJs, buffers.glb and index_maps.npz; read back as the buffer layout),
``package`` (baked.glb, lapse.json, shadow_uint32.npz, transfer_noise.npz and baked_view.png), ``site`` (the
folder `meshprep web` wrote, checked and read by its server), ``picture``
(a PNG drawn on request), ``frames`` (PNG frames), ``video`` (.mp4 or .gif), and
``folder`` (a folder a stage fills itself: the synthetic scene).
"""

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from meshprep.formats.video import write_video
from meshprep.infra.atomic import atomic_path, output_dir, write_npz, write_text
from meshprep.infra.errors import InputError, require_files


@dataclass(frozen=True)
class Kind:
    """How one kind of artefact is read and written.

    ``load(path)`` reads it; ``save(obj, path)`` writes it (a file atomically; a folder kind
    into the existing, empty folder ``path``) and returns it as stored; ``stored(obj)`` the
    stored form without writing; ``suffixes`` the file suffixes it may be written as (the
    command line checks an output's suffix before any work).
    """

    name: str
    load: Callable | None = None
    save: Callable | None = None
    stored: Callable | None = None
    suffixes: tuple = ()
    folder: bool = False

    def check_output(self, path, option):
        """Refuse an output path this kind cannot be written as (before any work)."""
        if self.suffixes and Path(path).suffix.lower() not in self.suffixes:
            names = " or ".join(self.suffixes)
            raise InputError(f"{path}: {option} must name a {names} file")

    def as_stored(self, obj):
        return obj if self.stored is None or obj is None else self.stored(obj)


@dataclass
class Picture:
    """A picture a stage can draw: ``draw(path, *args)`` once asked for (drawing is the
    costly part, so it waits for a writer)."""

    draw: Callable
    args: tuple = ()

    def __call__(self, path):
        self.draw(path, *self.args)
        return path


@dataclass
class Frames:
    """Rendered frames: ``images`` {label: uint8 (H, W, 3)}; written as ``frame_<label>.png``
    in a folder, or as one PNG."""

    images: dict


@dataclass
class Video:
    """Frames of one size and their rate, for :func:`meshprep.formats.video.write_video`."""

    frames: list
    fps: float


@dataclass
class FolderContent:
    """A folder's content that its stage writes itself: ``write(folder)``."""

    write: Callable
    value: Any = None


# -- readers and writers ---------------------------------------------------------------------

def _load_scene(path):
    from meshprep.formats.manifest import load_scene

    return load_scene(path)


def _load_mesh(path, units="m"):
    from meshprep.formats.meshio import load_mesh

    return load_mesh(path, units)


def _save_mesh(mesh, path, double=None):
    from meshprep.formats.meshio import ply_stored, write_mesh

    write_mesh(path, mesh, double)
    if Path(path).suffix.lower() == ".ply":
        return ply_stored(mesh, double)
    return _load_mesh(path)  # OBJ stores text: read back what was written


def _stored_mesh(mesh, double=None):
    from meshprep.formats.meshio import ply_stored

    return ply_stored(mesh, double)


def _load_json(path, what):
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (give {what})")
    try:
        return json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def _load_lapse(path):
    doc = _load_json(path, "the lapse.json that `meshprep sky` wrote")
    if not isinstance(doc, dict) or doc.get("format") != "meshprep lapse 1" or not doc.get("entries"):
        raise InputError(f"{path}: not a lapse table (no 'format': 'meshprep lapse 1' with entries); give the "
                         "lapse.json that `meshprep sky` wrote")
    check_lapse(doc, path)
    return doc


def _finite(value, shape):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return False
    return a.shape == shape and bool(np.isfinite(a).all())


def _whole(value, low=0):
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


#: how far a stored sun direction may be from unit length (`meshprep sky` rounds to 7 digits)
UNIT_TOLERANCE = 1e-4
#: how far a stored sun elevation may be from the direction's (rounded to 4 digits) [deg]
ELEVATION_TOLERANCE_DEG = 0.01


def check_lapse(doc, path):
    """Refuse a lapse table whose fields the stages read are missing, mistyped, not finite or
    inconsistent with each other (docs/design.md, the lapse table): ``shadow_steps x
    sky_per_step`` entries in order of time, each with its index and shadow step, a unit sun
    direction whose elevation is ``sun_elevation_deg``, no negative irradiance, and a probe
    index within the probes listed. The message names the first bad field."""
    import datetime as dt
    import math

    def bad(where, what):
        raise InputError(f"{path}: lapse table {where} {what}; give the lapse.json that `meshprep sky` wrote")

    for key in ("sh_order", "sky_per_step", "shadow_steps"):
        if not _whole(doc.get(key), 1):
            bad(f"'{key}'", "is not a whole number in range")
    if doc["sh_order"] not in (1, 2):
        bad("'sh_order'", f"is {doc['sh_order']} (1 or 2)")
    n_coeff = (doc["sh_order"] + 1) ** 2
    entries = doc["entries"]
    if not isinstance(entries, list):
        bad("'entries'", "is not a list")
    per = doc["sky_per_step"]
    if len(entries) != doc["shadow_steps"] * per:
        bad("'entries'", f"holds {len(entries)} entries, not shadow_steps x sky_per_step = "
            f"{doc['shadow_steps']} x {per}")
    probes = doc.get("probes")
    n_probes = len(probes) if isinstance(probes, list) else 0
    last = None
    for k, e in enumerate(entries):
        where = f"entries[{k}]"
        if not isinstance(e, dict):
            bad(where, "is not an object")
        checks = [("sun_direction_enu", _finite(e.get("sun_direction_enu"), (3,))),
                  ("sun_irradiance_rgb", _finite(e.get("sun_irradiance_rgb"), (3,))),
                  ("sky_sh_rgb", _finite(e.get("sky_sh_rgb"), (n_coeff, 3))),
                  ("sun_elevation_deg", _finite(e.get("sun_elevation_deg"), ())),
                  ("exposure_stops", _finite(e.get("exposure_stops"), ()))]
        if "sun_bounce_weights" in e:  # bake --bounced-sun
            checks.append(("sun_bounce_weights", _finite(e.get("sun_bounce_weights"), (4,))))
        for key, ok in checks:
            if not ok:
                bad(f"{where}.{key}", "is missing, of the wrong shape or not finite")
        if e.get("index") != k or isinstance(e.get("index"), bool):
            bad(f"{where}.index", f"is {e.get('index')!r}, not {k}")
        if e.get("shadow_step") != k // per or isinstance(e.get("shadow_step"), bool):
            bad(f"{where}.shadow_step", f"is {e.get('shadow_step')!r}, not {k // per} (entry {k} with "
                f"sky_per_step = {per})")
        d = np.asarray(e["sun_direction_enu"], np.float64)
        length = float(np.sqrt(d @ d))
        if abs(length - 1) > UNIT_TOLERANCE:
            bad(f"{where}.sun_direction_enu", f"has length {length:.6g}, not 1")
        elevation = float(e["sun_elevation_deg"])
        expected = math.degrees(math.asin(max(-1.0, min(1.0, d[2] / length))))
        if abs(elevation - expected) > ELEVATION_TOLERANCE_DEG:
            bad(f"{where}.sun_elevation_deg", f"is {elevation:.6g}, but the sun direction's elevation is "
                f"{expected:.4f}")
        if (np.asarray(e["sun_irradiance_rgb"], np.float64) < 0).any():
            bad(f"{where}.sun_irradiance_rgb", "is negative")
        if (np.asarray(e["sky_sh_rgb"], np.float64)[0] < 0).any():
            bad(f"{where}.sky_sh_rgb", "has a negative L00 (a sky's mean radiance is not negative)")
        if "sky_image_index" in e and not (_whole(e["sky_image_index"]) and e["sky_image_index"] < n_probes):
            bad(f"{where}.sky_image_index", f"is {e['sky_image_index']!r}, not one of the {n_probes} probes listed")
        try:
            stamp = dt.datetime.fromisoformat(str(e.get("time_local")))
        except ValueError:
            bad(f"{where}.time_local", "is not an ISO time")
        if stamp.tzinfo is None:
            bad(f"{where}.time_local", "has no UTC offset")
        if last is not None and stamp < last:
            bad(f"{where}.time_local", f"is before entry {k - 1}'s (entries are in order of time)")
        last = stamp


def lapse_text(doc):
    """lapse.json's text for the lapse table ``doc`` (one layout wherever it is written)."""
    return json.dumps(doc, indent=1) + "\n"


def _save_lapse(doc, path):
    text = lapse_text(doc)
    write_text(path, text)
    return json.loads(text)


def _stored_lapse(doc):
    return json.loads(lapse_text(doc))


def _save_json(doc, path):
    write_text(path, json.dumps(doc, indent=1) + "\n")
    return doc


def _buffer_layout(buffers):
    from meshprep.buffers.cut import BufferLayout

    return [BufferLayout(f"buffer_{k:04d}", b.mesh.faces, b.face_src, b.vert_src) for k, b in enumerate(buffers)]


def _save_buffers(buffers, folder):
    from meshprep.formats.gltf import albedo_key, write_glb
    from meshprep.formats.meshio import factor_dropped, write_obj, write_shared_atlases
    from meshprep.pipelines.pictures import buffers_picture

    folder = Path(folder)
    gl = []
    if any(factor_dropped(b.mesh) for b in buffers):  # once, naming no temporary path
        import logging

        logging.getLogger("meshprep.pipelines.artefacts").warning(
            "buffers: the buffer OBJ files keep an atlas's base-colour factor only as the material's Kd, which most "
            "readers ignore beside its map_Kd; buffers.glb keeps it")
    # an atlas once for the folder, named by every buffer OBJ that draws it (not a copy per buffer)
    shared = write_shared_atlases(folder, [b.mesh for b in buffers], stem="buffers_atlas")
    for k, b in enumerate(buffers):
        write_obj(folder / f"buffer_{k:04d}.obj", b.mesh, b.normals, warn=False, atlases=shared)
        attrs = {"POSITION": b.mesh.vertices, "NORMAL": b.normals}  # float64: stored relative to the origin
        if b.mesh.albedo is not None:
            attrs[albedo_key(b.mesh.textured)] = b.mesh.albedo.astype(np.float32)
        texture = None
        if b.mesh.textured:  # one atlas per buffer
            attrs["TEXCOORD_0"] = np.stack([b.mesh.uv[:, 0], 1.0 - b.mesh.uv[:, 1]], axis=1).astype(np.float32)
            texture = b.mesh.textures[int(b.mesh.material[b.mesh.faces[0, 0]])]
        gl.append({"name": f"buffer_{k:04d}", "indices": b.mesh.faces, "attributes": attrs, "texture": texture})
    write_glb(folder / "buffers.glb", gl, compress=getattr(buffers, "compress", False))
    write_npz(folder / "index_maps.npz", {**{f"face_src_{k:04d}": b.face_src for k, b in enumerate(buffers)},
                                          **{f"vert_src_{k:04d}": b.vert_src for k, b in enumerate(buffers)}})
    buffers_picture(folder / "buffers.png", buffers)
    return _buffer_layout(buffers)


def _load_buffers(folder):
    """The buffer layout of a folder ``meshprep buffers`` wrote: per buffer its faces (the
    glTF's indices), source faces and source vertices (index_maps.npz)."""
    from meshprep.buffers.cut import BufferLayout
    from meshprep.formats.gltf import read_glb

    glb, maps = require_files(folder, ("buffers.glb", "index_maps.npz"), "meshprep buffers")
    try:
        index = np.load(maps)
    except (OSError, ValueError) as exc:
        raise InputError(f"{maps}: not readable ({exc})") from None
    out = []
    for m in read_glb(glb, textures=False):
        name = m["name"]
        if f"face_src_{name[-4:]}" not in index.files:
            raise InputError(f"{maps}: no index maps for {name!r}; the folder's files do not belong together")
        out.append(BufferLayout(name, m["indices"], index[f"face_src_{name[-4:]}"].astype(np.int64),
                                index[f"vert_src_{name[-4:]}"].astype(np.int64)))
    return out


def _stored_buffers(buffers):
    return _buffer_layout(buffers)


def _save_package(result, folder):
    return result.write(Path(folder))


def check_site(site):
    """Refuse a folder that is not a site ``meshprep web`` wrote."""
    site = Path(site)
    if not site.is_dir():
        raise InputError(f"{site}: no such folder; write the site with `meshprep web PACKAGE --scene SCENE -o {site}`")
    missing = [n for n in ("index.html", "viewer.js", "shaders.js", "baked.glb", "lapse.json", "scene.json")
               if not (site / n).is_file()]
    if missing:
        raise InputError(f"{site}: not a site meshprep web wrote (it lacks {', '.join(missing)})")
    return site


def _load_site(folder):
    return check_site(folder)


def _load_package(folder):
    from meshprep.runtime.renderer import BakedPackage

    return BakedPackage.load(folder)


def _save_picture(picture, path):
    with atomic_path(path) as tmp:
        picture(Path(tmp))
    return path


def _save_png(image, path):
    import imagecodecs

    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(imagecodecs.png_encode(image))
    return path


def _save_frames(frames, path):
    path = Path(path)
    if path.suffix.lower() == ".png":  # one frame, named by the command line
        if len(frames.images) != 1:
            raise InputError(f"{path}: {len(frames.images)} frames cannot go to one PNG; give one time")
        _save_png(next(iter(frames.images.values())), path)
    else:  # a folder: frame_<label>.png each
        for label, image in frames.images.items():
            _save_png(image, path / f"frame_{label}.png")
    return frames


def _save_video(video, path):
    write_video(path, video.frames, video.fps)
    return path


def _save_folder(content, folder):
    content.write(Path(folder))
    return content.value


KINDS = {k.name: k for k in [
    Kind("scene", load=_load_scene, suffixes=(".toml",)),
    Kind("mesh", load=_load_mesh, save=_save_mesh, stored=_stored_mesh, suffixes=(".ply", ".obj")),
    # a mesh whose coordinates go on in full (float64 PLY): the repaired filler, whose edge
    # midpoints stay where the subdivision put them
    Kind("mesh64", load=_load_mesh, save=lambda m, p: _save_mesh(m, p, True), stored=lambda m: _stored_mesh(m, True),
         suffixes=(".ply", ".obj")),
    Kind("meshes", load=_load_mesh),
    Kind("lapse", load=_load_lapse, save=_save_lapse, stored=_stored_lapse, suffixes=(".json",)),
    Kind("path", load=Path),
    Kind("site", load=_load_site, folder=True),
    Kind("probes"),
    Kind("sh", save=_save_json, suffixes=(".json",)),
    Kind("buffers", load=_load_buffers, save=_save_buffers, stored=_stored_buffers, folder=True),
    Kind("package", load=_load_package, save=_save_package, folder=True),
    Kind("picture", save=_save_picture, suffixes=(".png",)),
    Kind("frames", save=_save_frames, suffixes=(".png",)),
    Kind("video", save=_save_video, suffixes=(".mp4", ".gif")),
    Kind("folder", save=_save_folder, folder=True),
    # a model that writes itself as one GLB (``write(path)``, atomic): ``meshprep export``'s
    Kind("glb", save=lambda model, path: model.write(path), suffixes=(".glb",)),
]}


def save(kind, obj, path, force=True, owner=None):
    """Write ``obj`` as ``kind`` to ``path`` on the command line: a file atomically; a
    folder kind into a fresh folder that replaces ``path`` once complete, marked as written
    by the command ``owner`` (``force``: replace an existing non-empty folder that holds no
    marker; a folder another command wrote is refused; either before any work). Returns it
    as stored."""
    k = KINDS[kind]
    if k.folder:
        with output_dir(path, force, owner) as tmp:
            return k.save(obj, tmp)
    return k.save(obj, path)


# -- the files a scene manifest names ------------------------------------------------------

#: the parts of a scene that stages take (``upstream="scene.<part>"``)
SCENE_PARTS = ("chunks", "ground", "filler", "probes")


def part_files(scene, part):
    """The files ``scene.<part>`` names (a list of paths; empty when the scene has none)."""
    if part == "chunks":
        return list(scene.model.chunks)
    if part in ("ground", "filler"):
        path = getattr(scene.model, part)
        return [path] if path else []
    if part == "probes":
        return list(scene.sky.probes) if scene.sky else []
    raise KeyError(f"a scene has no part {part!r}; it has {', '.join(SCENE_PARTS)}")


def scene_files(scene, part):
    """Every file behind ``scene.<part>``: :func:`part_files` and, for meshes, the files each
    names (MTL libraries, atlases, glTF buffers) — what the run's cache key hashes and what no
    output may overwrite."""
    from meshprep.formats.meshio import companion_files

    files = part_files(scene, part)
    if part == "probes":
        return files
    return [f for p in files for f in [p, *companion_files(p)]]


class MeshFiles(Sequence):
    """Mesh files read when they are asked for, a file at a time (a scan's chunks): a
    sequence of Mesh that does not hold them, so a stage that needs one chunk at a time
    (lod's streamed reading) never has the whole model in memory. Iterating shows a
    progress bar; ``list(files)`` reads them all."""

    def __init__(self, paths, units="m", progress=None, label="reading chunks"):
        self.paths, self.units, self.progress, self.label = list(paths), units, progress, label

    def __len__(self):
        return len(self.paths)

    def __getitem__(self, i):
        from meshprep.formats.meshio import load_mesh

        if isinstance(i, slice):
            return [load_mesh(p, self.units) for p in self.paths[i]]
        return load_mesh(self.paths[i], self.units)

    def __iter__(self):
        from meshprep.formats.meshio import load_mesh
        from meshprep.infra.progress import Silent

        with (self.progress or Silent()).task(self.label, total=len(self.paths)) as advance:
            for path in self.paths:
                yield load_mesh(path, self.units)
                advance()


def scene_part(scene, part, progress=None):
    """``scene.<part>`` loaded: ``chunks`` a :class:`MeshFiles` (a sequence of Mesh, one per
    chunk file, each read when it is asked for), ``ground`` and ``filler`` a Mesh or None,
    ``probes`` the list of probe paths (the sky stage reads them one at a time). Meshes are
    read in the manifest's ``[model] units``."""
    from meshprep.formats.meshio import load_mesh

    files = part_files(scene, part)
    if part == "probes":
        return files
    units = scene.model.units
    if part == "chunks":
        return MeshFiles(files, units, progress)
    return load_mesh(files[0], units) if files else None


def load_scene_meshes(scene, progress=None):
    """The scene's chunks (one Mesh, concatenated), ground and filler (Mesh or None), checked."""
    from meshprep.core.mesh import concatenate

    return (concatenate(scene_part(scene, "chunks", progress), name="chunks"), scene_part(scene, "ground"),
            scene_part(scene, "filler"))
