"""The triangle mesh that flows between stages, and the checks made at its boundary."""

from dataclasses import dataclass, field

import numpy as np

from meshprep.core import tolerance
from meshprep.core.colour import DEFAULT_ALBEDO
from meshprep.infra.errors import MeshError


@dataclass
class Mesh:
    """An indexed triangle mesh with optional per-vertex albedo and texture atlases.

    Attributes
    ----------
    vertices : (n_verts, 3) float64 [m, ENU]
    faces : (n_faces, 3) int64 — indices into ``vertices``
    albedo : (n_verts, 3) float32 [0, 1, linear] or None — for a textured vertex, the mean
        albedo of the texels around it (:func:`meshprep.core.texture.vertex_albedo`)
    name : str — where it came from, for messages
    uv : (n_verts, 2) float32 or None — texture coordinates (v up, wrapping); vertices on a
        UV seam are duplicated, at the same position
    material : (n_verts,) int32 or None — index into ``textures`` of the vertex's atlas, -1
        where untextured; a vertex belongs to one atlas, so a face's atlas is its first
        corner's (:meth:`face_material`)
    textures : list of :class:`meshprep.core.texture.Texture`
    """

    vertices: np.ndarray
    faces: np.ndarray
    albedo: np.ndarray | None = None
    name: str = "mesh"
    meta: dict = field(default_factory=dict)
    uv: np.ndarray | None = None
    material: np.ndarray | None = None
    textures: list = field(default_factory=list)

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.albedo is not None:
            self.albedo = np.ascontiguousarray(self.albedo, dtype=np.float32).reshape(-1, 3)
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float32).reshape(-1, 2)
            if self.material is None:
                self.material = np.zeros(len(self.uv), np.int32)
        if self.material is not None:
            self.material = np.ascontiguousarray(self.material, dtype=np.int32).reshape(-1)
        self.textures = list(self.textures)

    @property
    def textured(self):
        """Whether any face is textured."""
        return self.uv is not None and bool(self.textures) and bool((self.material >= 0).any())

    def texture_summary(self):
        """For a stage's report: the atlases its faces use and the textured triangles (None
        where the mesh is untextured)."""
        if not self.textured:
            return None
        fm = self.face_material()
        used = np.unique(fm[fm >= 0])
        return {"atlases": int(len(used)), "textured_triangles": int((fm >= 0).sum()),
                "atlas_texels": int(sum(self.textures[k].size[0] * self.textures[k].size[1] for k in used))}

    def face_material(self):
        """(n_faces,) int32: each face's atlas (its first corner's), -1 where untextured."""
        if self.material is None:
            return np.full(self.n_faces, -1, np.int32)
        return self.material[self.faces[:, 0]] if self.n_faces else np.zeros(0, np.int32)

    def texture_fields(self, index):
        """The ``uv``, ``material`` and ``textures`` keywords of a mesh holding the vertices
        ``index`` (an index array or bool mask) of this one."""
        if self.uv is None:
            return {}
        return {"uv": self.uv[index], "material": self.material[index], "textures": self.textures}

    @property
    def n_faces(self):
        return len(self.faces)

    @property
    def n_verts(self):
        return len(self.vertices)

    def bounds(self):
        """(2, 3) float64 [m]: min and max corner of the vertices used by faces."""
        if len(self.faces):
            mask = np.zeros(self.n_verts, bool)
            mask[self.faces.reshape(-1)] = True
            used = self.vertices[mask]
        else:
            used = self.vertices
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
        sub = Mesh(self.vertices[used], vert_map[faces], albedo, name or self.name, **self.texture_fields(used))
        return sub, face_src, vert_map


def row_digests(rows, salt=0):
    """(n,) uint64: a digest of each row's float64 bytes (-0.0 taken as 0.0), and ``salt``
    (splitmix64's finaliser over the words)."""
    w = np.ascontiguousarray(np.asarray(rows, np.float64) + 0.0).view(np.uint64).reshape(len(rows), -1)
    h = np.full(len(w), (0x9E3779B97F4A7C15 * (int(salt) + 1)) % (1 << 64), np.uint64)
    for j in range(w.shape[1]):
        x = h ^ w[:, j]
        x ^= x >> np.uint64(30)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(27)
        x *= np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(31)
        h = x
    return h


def _unique_rows(key):
    """The ``return_index`` and ``return_inverse`` of ``np.unique(key, axis=0)`` for float64
    rows (the groups of equal rows, -0.0 equal to 0.0, and per group its first row's index;
    the groups' order aside), through a 64-bit digest of each row's bytes sorted as one
    number — much faster than sorting rows; a digest shared by rows that differ, a NaN or no
    row falls back to the rows."""
    if not len(key) or np.isnan(key).any():  # NaN rows: np.unique's own rule for them
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        return first, inverse.reshape(-1)
    w = np.ascontiguousarray(key + 0.0).view(np.uint64).reshape(len(key), -1)  # -0.0 is 0.0
    _, first, inverse = np.unique(row_digests(key), return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if not np.array_equal(w[first[inverse]], w):  # two rows, one digest
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    return first, inverse


def weld_arrays(V, F, tol=0.0, extra=None):
    """Merge vertices that coincide (``tol`` 0) or fall in one ``tol``-sized grid cell [m]
    — and, where ``extra`` (n_verts, k) is given, agree in it exactly (texture coordinates
    and atlas: a UV seam stays two vertices at one position).

    Returns ``(V_new, F_new, vert_map)``: the first occurrence of each vertex is kept, in the
    original order (deterministic and cache-local); ``vert_map`` (n_verts,) maps old to new.
    """
    V = np.asarray(V, np.float64)
    key = V if tol == 0 else np.round(V / tol)
    if extra is not None:
        key = np.hstack([key, np.asarray(extra, np.float64).reshape(len(V), -1)])
    first, inverse = _unique_rows(np.ascontiguousarray(key, np.float64))
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vert_map = rank[inverse.reshape(-1)]
    return V[first[order]], vert_map[np.asarray(F, np.int64)], vert_map


def weld(mesh, tol=0.0):
    """:func:`weld_arrays` on a Mesh (albedo follows the kept vertices; vertices with
    different texture coordinates or atlases are not merged); returns ``(mesh, vert_map)``."""
    extra = None if mesh.uv is None else np.hstack([mesh.uv, mesh.material[:, None]])
    V, F, vert_map = weld_arrays(mesh.vertices, mesh.faces, tol, extra)
    first = np.full(len(V), -1, np.int64)
    first[vert_map[::-1]] = np.arange(mesh.n_verts)[::-1]  # the first original
    albedo = None if mesh.albedo is None else mesh.albedo[first]
    return Mesh(V, F, albedo, mesh.name, **mesh.texture_fields(first)), vert_map


def concatenate(meshes, name="mesh", default_albedo=None):
    """Join meshes into one (no welding). Albedo is kept if any part has it.

    Parts without albedo get ``default_albedo`` (3,) [0, 1], or :data:`~meshprep.core.colour.DEFAULT_ALBEDO`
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
    return Mesh(vertices, faces, albedo, name, **join_textures(meshes))


def join_textures(meshes):
    """The ``uv``, ``material`` and ``textures`` keywords of the meshes joined in order: one
    list of atlases (an atlas two meshes share — the same image and factor — kept once), the
    vertices' atlas indices renumbered into it; untextured parts get atlas -1, UV (0, 0)."""
    if not any(m.uv is not None for m in meshes):
        return {}
    textures, where, uv, material = [], {}, [], []
    for m in meshes:
        if m.uv is None:
            uv.append(np.zeros((m.n_verts, 2), np.float32))
            material.append(np.full(m.n_verts, -1, np.int32))
            continue
        remap = np.full(len(m.textures) + 1, -1, np.int32)  # remap[-1] = -1: untextured stays so
        for k, tex in enumerate(m.textures):
            key = tex.key()
            if key not in where:
                where[key] = len(textures)
                textures.append(tex)
            remap[k] = where[key]
        uv.append(m.uv)
        material.append(remap[m.material])
    return {"uv": np.concatenate(uv), "material": np.concatenate(material), "textures": textures}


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
    if mesh.uv is not None:
        check_texture_coordinates(mesh, name)
    return mesh


def check_texture_coordinates(mesh, name):
    """Raise :class:`MeshError` where texture coordinates are NaN or infinite, index a
    missing atlas, or a face mixes textured and untextured corners. Coordinates outside
    [0, 1] are data: the atlas repeats."""
    if len(mesh.uv) != mesh.n_verts or len(mesh.material) != mesh.n_verts:
        raise MeshError(f"{name}: {len(mesh.uv)} texture coordinates for {mesh.n_verts} vertices")
    used = np.zeros(mesh.n_verts, bool)
    used[mesh.faces.reshape(-1)] = True
    textured = used & (mesh.material >= 0)
    bad = textured & ~np.isfinite(mesh.uv).all(axis=1)
    if bad.any():
        raise MeshError(f"{name}: {int(bad.sum())} vertices have NaN or infinite texture coordinates "
                        f"(first: vertex {int(np.flatnonzero(bad)[0])}); repair the UV layout before running meshprep")
    if (mesh.material >= len(mesh.textures)).any():
        raise MeshError(f"{name}: vertices name texture atlas {int(mesh.material.max())}, "
                        f"the mesh has {len(mesh.textures)}")
    m = mesh.material[mesh.faces]
    mixed = (m != m[:, :1]).any(axis=1)
    if mixed.any():
        first = int(np.flatnonzero(mixed)[0])
        raise MeshError(f"{name}: {int(mixed.sum())} faces mix corners of different texture atlases or corners "
                        f"without texture coordinates (first: face {first}); give every corner of a textured "
                        "face its texture coordinates")
