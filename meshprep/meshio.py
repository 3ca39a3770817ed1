"""One mesh loader for every stage, and the binary PLY writer used between stages.

Vertex colours in files are 8-bit *linear* albedo (value / 255), the same numbers that
glTF's COLOR_0 holds; that is how meshprep writes them and how it reads them back.
"""

import contextlib
import os
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import MeshError
from .mesh import Mesh, check_mesh

#: metres per unit, for the manifest's ``[model] units``
UNITS = {"m": 1.0, "dm": 0.1, "cm": 0.01, "mm": 0.001, "km": 1000.0, "ft": 0.3048, "in": 0.0254}

#: suffixes read by trimesh, with the name we give them in messages
TRIMESH_FORMATS = {".obj": "OBJ", ".ply": "PLY", ".stl": "STL", ".off": "OFF", ".glb": "glTF", ".gltf": "glTF"}


def mesh_format(path):
    """The format name of ``path`` from its suffix, or None if meshprep cannot read it."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".json") or name.endswith(".city.json"):
        return "CityJSON"
    return TRIMESH_FORMATS.get(path.suffix.lower())


def load_mesh(path, units="m", check=True):
    """Read a mesh file into a :class:`~meshprep.mesh.Mesh` [m].

    Parameters
    ----------
    path : str or Path
        OBJ, PLY, STL, OFF, glTF/GLB (anything trimesh reads; a scene is flattened with its
        node transforms) or CityJSON (``.json``).
    units : str
        Unit of the file's coordinates, a key of :data:`UNITS`; coordinates are scaled to m.
    check : bool
        Refuse empty meshes, NaN/inf vertices and out-of-range indices (default).

    Raises
    ------
    MeshError
        With the file name and what is wrong with it.
    """
    path = Path(path)
    if units not in UNITS:
        raise MeshError(f"{path}: unknown units {units!r}; use one of {', '.join(UNITS)}")
    if not path.exists():
        raise MeshError(f"{path}: no such file")
    if not path.is_file():
        raise MeshError(f"{path}: not a file")
    if not os.access(path, os.R_OK):
        raise MeshError(f"{path}: not readable (check its permissions)")
    fmt = mesh_format(path)
    if fmt is None:
        raise MeshError(f"{path}: unknown mesh format {path.suffix!r}; "
                        f"meshprep reads {', '.join(sorted(set(TRIMESH_FORMATS.values())))} and CityJSON")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty (0 bytes)")
    if fmt == "CityJSON":
        from .cityjson import load_cityjson

        with quiet_reader():
            mesh = load_cityjson(path)
    else:
        mesh = _load_trimesh(path, fmt)
    if UNITS[units] != 1.0:
        mesh.vertices = mesh.vertices * UNITS[units]
    if check:
        check_mesh(mesh, str(path))
    return mesh


def _load_trimesh(path, fmt):
    import trimesh

    from .claims import check_claims

    check_claims(path, fmt)  # counts a header claims that the file cannot hold: refused before allocating
    try:
        with quiet_reader():
            loaded = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise MeshError(f"{path}: cannot read as {fmt}: {_reason(exc)}") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: holds no triangle mesh (read as {type(loaded).__name__})")
    try:
        vertices = np.asarray(loaded.vertices, dtype=np.float64)
        if fmt == "glTF":  # glTF is y-up (trimesh applied the node transforms): turn it to z-up
            from .gltf import gltf_to_enu

            vertices = gltf_to_enu(vertices)
        faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
        albedo = None
        visual = getattr(loaded, "visual", None)
        if visual is not None and getattr(visual, "kind", None) == "vertex":
            colors = np.asarray(visual.vertex_colors)
            if colors.shape[0] == len(vertices):
                albedo = colors[:, :3].astype(np.float32) / 255.0
        elif visual is not None and getattr(visual, "kind", None) == "texture":
            albedo = _texture_albedo(path, visual, len(vertices))
        return Mesh(vertices, faces, albedo, str(path))
    except (ValueError, TypeError, IndexError) as exc:  # ragged or mistyped arrays from a corrupt file
        raise MeshError(f"{path}: cannot read as {fmt}: {_reason(exc)}") from None


def _texture_albedo(path, visual, n_verts):
    """(n_verts, 3) float32 linear albedo from a texture atlas, sampled at each vertex's UV
    (trimesh's nearest texel), decoded from sRGB and multiplied by the base colour factor;
    None, with a warning, where the atlas cannot be sampled. meshprep keeps colour per vertex:
    detail finer than the mesh is lost, and the warning says so."""
    import logging

    from .colour import srgb_to_linear

    log = logging.getLogger("meshprep.meshio")
    try:
        with quiet_reader():
            colors = np.asarray(visual.to_color().vertex_colors)
    except Exception as exc:  # a missing or unreadable image, no UVs: trimesh raises many types
        log.warning("%s: its texture could not be sampled (%s); it is rendered with the default grey albedo",
                    path, _reason(exc))
        return None
    if colors.ndim != 2 or colors.shape[0] != n_verts:
        log.warning("%s: its texture gave no colour per vertex; it is rendered with the default grey albedo", path)
        return None
    material = getattr(visual, "material", None)
    factor = getattr(material, "baseColorFactor", None)
    f = None if factor is None else np.asarray(factor, np.float64).reshape(-1)[:3]
    if f is not None and f.max() > 1.0:
        f = f / 255.0  # trimesh keeps the factor as 8-bit
    textured = getattr(material, "baseColorTexture", None) is not None or getattr(material, "image", None) is not None
    if textured:  # glTF: the base colour is the factor (linear) times the texture (sRGB)
        albedo = srgb_to_linear(colors[:, :3] / 255.0) * (1.0 if f is None else f)
    elif f is not None:  # a factor alone is linear already
        albedo = np.broadcast_to(f, (n_verts, 3)).copy()
    else:
        albedo = srgb_to_linear(colors[:, :3] / 255.0)
    log.warning("%s: its texture atlas is sampled at the %d vertices (meshprep keeps colour per vertex: "
                "detail finer than the mesh is lost)", path, n_verts)
    return np.clip(albedo, 0.0, 1.0).astype(np.float32)


@contextlib.contextmanager
def quiet_reader():
    """A reader's own chatter kept off the terminal: trimesh logs tracebacks for the formats it
    tries on a corrupt file, numpy warns of overflows; the error meshprep raises is the one line."""
    import logging
    import warnings

    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _reason(exc):
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


#: the suffixes meshprep writes meshes as
WRITE_SUFFIXES = (".ply", ".obj")


def _ply_double(V, double):
    if double is None:
        double = bool(len(V)) and float(np.abs(V).max()) > 1e4
    return bool(double)


def ply_stored(mesh, double=None):
    """The mesh :func:`write_ply` stores, as :func:`load_mesh` reads it back: coordinates
    rounded to float32 unless stored as float64, albedo to 8 bits. What a stage hands on is
    then the same whether the next stage reads the file or takes it from memory."""
    V = mesh.vertices
    if not _ply_double(V, double):
        V = V.astype(np.float32).astype(np.float64)
    albedo = None
    if mesh.albedo is not None:
        albedo = np.clip(np.rint(np.asarray(mesh.albedo) * 255.0), 0, 255).astype(np.uint8).astype(np.float32) / 255.0
    return Mesh(V, mesh.faces, albedo, mesh.name, dict(mesh.meta))


def write_mesh(path, mesh, double=None):
    """Write ``mesh`` as PLY or OBJ by the suffix of ``path``, atomically (``double``: as
    :func:`write_ply`)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        write_ply(path, mesh, double)
    elif suffix == ".obj":
        write_obj(path, mesh)
    else:
        raise MeshError(f"{path}: output must be .ply or .obj")


def write_ply(path, mesh, double=None):
    """Write ``mesh`` as binary little-endian PLY, atomically, byte-for-byte deterministic.

    Parameters
    ----------
    double : bool or None
        Store coordinates as float64. ``None`` picks float64 when any coordinate is beyond
        10^4 m (georeferenced data), where float32 would lose millimetres.
    """
    V = mesh.vertices
    double = _ply_double(V, double)
    vtype = "<f8" if double else "<f4"
    fields = [("x", vtype), ("y", vtype), ("z", vtype)]
    if mesh.albedo is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert = np.empty(len(V), dtype=fields)
    vert["x"], vert["y"], vert["z"] = V[:, 0], V[:, 1], V[:, 2]
    if mesh.albedo is not None:
        rgb = np.clip(np.rint(np.asarray(mesh.albedo) * 255.0), 0, 255).astype(np.uint8)
        vert["red"], vert["green"], vert["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    face = np.empty(len(mesh.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = mesh.faces
    ptype = "double" if double else "float"
    header = ["ply", "format binary_little_endian 1.0", "comment written by meshprep",
              f"element vertex {len(V)}", f"property {ptype} x", f"property {ptype} y", f"property {ptype} z"]
    if mesh.albedo is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())


def write_obj(path, mesh, normals=None):
    """Write ``mesh`` as Wavefront OBJ, atomically: ``v x y z [r g b]`` (linear albedo in
    [0, 1], the common vertex-colour extension), ``vn`` if ``normals`` (n_verts, 3), faces
    1-based."""
    V = np.asarray(mesh.vertices)
    cols = [V]
    fmt = "v %.9g %.9g %.9g"
    if mesh.albedo is not None:
        cols.append(np.asarray(mesh.albedo, np.float64))
        fmt += " %.4f %.4f %.4f"
    lines = [f"# meshprep: {mesh.n_verts} vertices, {mesh.n_faces} triangles"]
    body = "\n".join(fmt % tuple(row) for row in np.hstack(cols))
    parts = ["\n".join(lines), body]
    F = np.asarray(mesh.faces) + 1
    if normals is not None:
        parts.append("\n".join("vn %.6f %.6f %.6f" % tuple(n) for n in np.asarray(normals)))
        parts.append("\n".join("f %d//%d %d//%d %d//%d" % (a, a, b, b, c, c) for a, b, c in F))
    else:
        parts.append("\n".join("f %d %d %d" % tuple(f) for f in F))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(parts) + "\n")
