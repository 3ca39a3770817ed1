"""The triangle mesh that flows between stages, and the checks made at its boundary."""

from dataclasses import dataclass, field

import numpy as np

from . import tolerance
from .colour import DEFAULT_ALBEDO
from .errors import MeshError


@dataclass
class Mesh:
    """An indexed triangle mesh with optional per-vertex albedo.

    Attributes
    ----------
    vertices : (n_verts, 3) float64 [m, ENU]
    faces : (n_faces, 3) int64 — indices into ``vertices``
    albedo : (n_verts, 3) float32 [0, 1, linear] or None
    name : str — where it came from, for messages
    """

    vertices: np.ndarray
    faces: np.ndarray
    albedo: np.ndarray | None = None
    name: str = "mesh"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.albedo is not None:
            self.albedo = np.ascontiguousarray(self.albedo, dtype=np.float32).reshape(-1, 3)

    @property
    def n_faces(self):
        return len(self.faces)

    @property
    def n_verts(self):
        return len(self.vertices)

    def bounds(self):
        """(2, 3) float64 [m]: min and max corner of the vertices used by faces."""
        used = self.vertices[np.unique(self.faces)] if len(self.faces) else self.vertices
        return np.array([used.min(axis=0), used.max(axis=0)])

    def triangles(self):
        """(n_faces, 3, 3) float64 [m]: the corner positions of every face."""
        return self.vertices[self.faces]

    def face_areas(self):
        """(n_faces,) float64 [m²]."""
        tri = self.triangles()
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def degenerate_faces(self):
        """(n_faces,) bool: faces with a repeated index or (numerically) zero area."""
        f = self.faces
        repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
        scale = max(float(np.ptp(self.vertices, axis=0).max()) if len(self.vertices) else 1.0, tolerance.AREA)
        return repeated | (self.face_areas() <= (tolerance.AREA * scale) ** 2)

    def submesh(self, face_mask, name=None):
        """A new mesh holding the selected faces and only the vertices they use.

        Returns ``(mesh, face_src, vert_map)``: ``face_src`` (n_new_faces,) int64 maps new
        faces to old ones; ``vert_map`` (n_verts,) int64 maps old vertices to new, -1 if
        dropped.
        """
        face_src = np.flatnonzero(face_mask)
        faces = self.faces[face_src]
        used = np.unique(faces)
        vert_map = np.full(self.n_verts, -1, dtype=np.int64)
        vert_map[used] = np.arange(len(used))
        albedo = None if self.albedo is None else self.albedo[used]
        sub = Mesh(self.vertices[used], vert_map[faces], albedo, name or self.name)
        return sub, face_src, vert_map


def weld_arrays(V, F, tol=0.0):
    """Merge vertices that coincide (``tol`` 0) or fall in one ``tol``-sized grid cell [m].

    Returns ``(V_new, F_new, vert_map)``: the first occurrence of each vertex is kept, in the
    original order (deterministic and cache-local); ``vert_map`` (n_verts,) maps old to new.
    """
    V = np.asarray(V, np.float64)
    key = V if tol == 0 else np.round(V / tol)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vert_map = rank[inverse.reshape(-1)]
    return V[first[order]], vert_map[np.asarray(F, np.int64)], vert_map


def weld(mesh, tol=0.0):
    """:func:`weld_arrays` on a Mesh (albedo follows the kept vertices); returns ``(mesh, vert_map)``."""
    V, F, vert_map = weld_arrays(mesh.vertices, mesh.faces, tol)
    albedo = None
    if mesh.albedo is not None:
        first = np.full(len(V), -1, np.int64)
        first[vert_map[::-1]] = np.arange(mesh.n_verts)[::-1]  # the first original
        albedo = mesh.albedo[first]
    return Mesh(V, F, albedo, mesh.name), vert_map


def concatenate(meshes, name="mesh", default_albedo=None):
    """Join meshes into one (no welding). Albedo is kept if any part has it.

    Parts without albedo get ``default_albedo`` (3,) [0, 1], or :data:`~meshprep.colour.DEFAULT_ALBEDO`
    if None.
    """
    meshes = list(meshes)
    if not meshes:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), None, name)
    offsets = np.cumsum([0] + [m.n_verts for m in meshes[:-1]])
    vertices = np.concatenate([m.vertices for m in meshes])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])
    albedo = None
    if any(m.albedo is not None for m in meshes):
        fill = np.asarray(default_albedo if default_albedo is not None else DEFAULT_ALBEDO, np.float32)
        albedo = np.concatenate(
            [m.albedo if m.albedo is not None else np.broadcast_to(fill, (m.n_verts, 3)) for m in meshes]
        )
    return Mesh(vertices, faces, albedo, name)


#: the largest coordinate a mesh may hold [m]: a thousand times the Earth's radius, well beyond
#: any georeferenced frame (ECEF, UTM, national grids), and far from float64 overflow in areas
MAX_COORDINATE = 1e10


def check_mesh(mesh, name=None):
    """Raise :class:`MeshError` unless ``mesh`` holds finite vertices and valid triangles.

    Degenerate and non-manifold faces are data, not errors; stages report them.
    """
    name = name or mesh.name
    if mesh.n_faces == 0 or mesh.n_verts == 0:
        raise MeshError(f"{name}: the mesh is empty ({mesh.n_verts} vertices, {mesh.n_faces} triangles); "
                        "give a file that holds triangles")
    bad = ~np.isfinite(mesh.vertices).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise MeshError(f"{name}: {int(bad.sum())} vertices have NaN or infinite coordinates "
                        f"(first: vertex {first}); repair or remove them before running meshprep")
    far = np.abs(mesh.vertices).max(axis=1) > MAX_COORDINATE
    if far.any():
        raise MeshError(f"{name}: {int(far.sum())} vertices lie beyond {MAX_COORDINATE:.0e} m from the origin "
                        f"(first: vertex {int(np.flatnonzero(far)[0])}); wrong units or a corrupt file")
    lo, hi = int(mesh.faces.min()), int(mesh.faces.max())
    if lo < 0 or hi >= mesh.n_verts:
        out = int(((mesh.faces < 0) | (mesh.faces >= mesh.n_verts)).any(axis=1).sum())
        raise MeshError(f"{name}: {out} faces index vertices outside 0..{mesh.n_verts - 1} "
                        f"(found {lo}..{hi}); the file is corrupt")
    if mesh.degenerate_faces().all():
        raise MeshError(f"{name}: every one of its {mesh.n_faces} faces is degenerate (zero area or a repeated "
                        "corner); the file holds no surface")
    if mesh.albedo is not None and len(mesh.albedo) != mesh.n_verts:
        raise MeshError(f"{name}: {len(mesh.albedo)} colours for {mesh.n_verts} vertices")
    return mesh
