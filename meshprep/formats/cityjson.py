"""CityJSON buildings as one triangle mesh.

Every surface (a polygon with optional holes, in 3D) is triangulated in its own plane with
earcut. The file's ``transform`` is applied in float64, so georeferenced coordinates
(10^6 m) stay exact to the file's own resolution (its ``scale``, typically 1 mm).
Per city object the geometry with the highest level of detail is used.
"""

import json
from pathlib import Path

import numpy as np

from meshprep.core.mesh import Mesh
from meshprep.infra.errors import MeshError


def _surfaces(geometry):
    """Yield the surfaces (lists of rings of vertex indices) of one CityJSON geometry."""
    kind = geometry.get("type")
    b = geometry.get("boundaries", [])
    if kind in ("MultiSurface", "CompositeSurface"):
        yield from b
    elif kind == "Solid":
        for shell in b:
            yield from shell
    elif kind in ("MultiSolid", "CompositeSolid"):
        for solid in b:
            for shell in solid:
                yield from shell
    # MultiPoint, MultiLineString and GeometryInstance hold no surfaces


def _lod(geometry):
    try:
        return float(geometry.get("lod", 0))
    except (TypeError, ValueError):
        return 0.0


def triangulate_polygon_3d(points, ring_ends):
    """Triangulate one planar polygon with holes given in 3D.

    Parameters
    ----------
    points : (n_points, 3) float64 [m] — outer ring then hole rings, no repeated end point
    ring_ends : (n_rings,) int — end index (exclusive) of each ring in ``points``

    Returns
    -------
    (n_tris, 3) int64 — indices into ``points``; empty for degenerate polygons.
    """
    import mapbox_earcut

    if len(points) < 3:
        return np.zeros((0, 3), np.int64)
    c = points.mean(axis=0)
    q = points - c
    # Newell's normal of the outer ring: robust for non-convex and nearly planar rings
    outer = q[: ring_ends[0]]
    nxt = np.roll(outer, -1, axis=0)
    normal = np.array([
        np.sum((outer[:, 1] - nxt[:, 1]) * (outer[:, 2] + nxt[:, 2])),
        np.sum((outer[:, 2] - nxt[:, 2]) * (outer[:, 0] + nxt[:, 0])),
        np.sum((outer[:, 0] - nxt[:, 0]) * (outer[:, 1] + nxt[:, 1])),
    ])
    length = np.linalg.norm(normal)
    if not np.isfinite(length) or length == 0:
        return np.zeros((0, 3), np.int64)
    normal /= length
    helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = np.stack([q @ e1, q @ e2], axis=1)
    tri = mapbox_earcut.triangulate_float64(uv, np.asarray(ring_ends, dtype=np.uint32))
    return np.asarray(tri, dtype=np.int64).reshape(-1, 3)


def load_cityjson(path):
    """Read a CityJSON file (1.0 – 2.0) into a :class:`Mesh` in the file's CRS [m]."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MeshError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise MeshError(f"{path}: its JSON nests arrays or objects too deeply to read") from None
    if not isinstance(doc, dict) or doc.get("type") != "CityJSON":
        raise MeshError(f"{path}: a .json mesh must be CityJSON (its \"type\" must be \"CityJSON\")")
    try:
        return _read_doc(doc, path)
    except MeshError:
        raise
    except RecursionError:
        raise MeshError(f"{path}: malformed CityJSON (its boundaries nest too deeply)") from None
    except (AttributeError, TypeError, ValueError, KeyError, IndexError, OverflowError) as exc:
        raise MeshError(f"{path}: malformed CityJSON ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                        "check it with cjio validate") from None


def _read_doc(doc, path):
    """The mesh of a parsed CityJSON document (a structure error raises from numpy or dict access)."""
    try:
        verts = np.asarray(doc["vertices"], dtype=np.float64).reshape(-1, 3)
    except (KeyError, ValueError, TypeError):
        raise MeshError(f"{path}: CityJSON \"vertices\" missing or not a list of [x, y, z]") from None
    transform = doc.get("transform")
    if transform:
        scale = np.asarray(transform.get("scale", [1, 1, 1]), dtype=np.float64)
        translate = np.asarray(transform.get("translate", [0, 0, 0]), dtype=np.float64)
        verts = verts * scale + translate
    n_verts = len(verts)

    out_faces = []
    skipped = 0
    for obj in doc.get("CityObjects", {}).values():
        geoms = [g for g in obj.get("geometry", []) if g.get("type") != "GeometryInstance"]
        if not geoms:
            continue
        best = max(_lod(g) for g in geoms)
        for geometry in (g for g in geoms if _lod(g) == best):
            for surface in _surfaces(geometry):
                rings = [np.asarray(r, dtype=np.int64) for r in surface if len(r)]
                if not rings:
                    continue
                idx = np.concatenate(rings)
                if idx.min() < 0 or idx.max() >= n_verts:
                    raise MeshError(f"{path}: a surface indexes vertex {int(idx.max())}, "
                                    f"but the file has {n_verts} vertices")
                ends = np.cumsum([len(r) for r in rings])
                tri = triangulate_polygon_3d(verts[idx], ends)
                if len(tri) == 0:
                    skipped += 1
                    continue
                out_faces.append(idx[tri])
    if not out_faces:
        raise MeshError(f"{path}: CityJSON file holds no surfaces to triangulate")
    faces = np.concatenate(out_faces)
    used = np.unique(faces)
    remap = np.full(n_verts, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    mesh = Mesh(verts[used], remap[faces], None, str(path))
    mesh.meta["degenerate_surfaces_skipped"] = skipped
    mesh.meta["crs"] = doc.get("metadata", {}).get("referenceSystem")
    return mesh
