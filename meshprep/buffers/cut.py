"""Cut a mesh into spatially compact render buffers (seed system: <= 20k triangles each).

Connected components that fit are kept whole; larger ones are cut by recursive bisection
of face centroids along the longest axis; the pieces are packed by bisection of their
centroids until a node holds at most ``max_triangles`` faces using at most
``max_vertices`` vertices (16-bit indices); each buffer is then vertex-cache optimised (meshoptimizer, Forsyth-style
``optimize_vertex_cache``) and its vertices reordered for fetch (``optimize_vertex_fetch_remap``).
"""

import time
from dataclasses import dataclass

import numpy as np

from meshprep.core.mesh import Mesh
from meshprep.core.normals import vertex_normals


@dataclass
class Buffer:
    """One render buffer.

    mesh : Mesh — its own vertices (shared border vertices duplicated) and faces
    face_src : (n_faces,) int64 — index of each face in the input mesh
    vert_src : (n_verts,) int64 — index of each vertex in the input mesh
    normals : (n_verts, 3) float32 — per-vertex normals of the input mesh
    """

    mesh: Mesh
    face_src: np.ndarray
    vert_src: np.ndarray
    normals: np.ndarray


@dataclass
class BufferLayout:
    """Where a mesh's elements went in its buffers: what a later stage needs to lay its own
    per-vertex data out the same way (bake's shadow bits and transfer), with no mesh data.

    name : str — ``buffer_NNNN``
    faces : (n_faces, 3) int64 — the buffer's triangles, indices into its own vertices
    face_src : (n_faces,) int64 — index of each face in the source mesh
    vert_src : (n_verts,) int64 — index of each vertex in the source mesh
    """

    name: str
    faces: np.ndarray
    face_src: np.ndarray
    vert_src: np.ndarray

    def matches(self, mesh):
        """Whether this layout was cut from ``mesh``: its faces are the source faces
        ``face_src`` through ``vert_src`` — the same corners in the same cyclic order (the
        vertex-cache optimiser may start a triangle at another corner; it never flips one)."""
        f, v = self.face_src, self.vert_src
        if len(f) and (f.min() < 0 or f.max() >= mesh.n_faces) or len(v) and (v.min() < 0 or v.max() >= mesh.n_verts):
            return False
        if len(self.faces) != len(f) or len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(v)):
            return False
        ours, theirs = v[self.faces], mesh.faces[f]
        same = np.zeros(len(f), bool)
        for shift in range(3):
            same |= (np.roll(ours, shift, axis=1) == theirs).all(axis=1)
        return bool(same.all())


def _bisect(mesh, faces, centroids, max_triangles, max_vertices):
    """Split ``faces`` by recursive median bisection until every piece fits."""
    out = []
    stack = [faces]
    for _ in range(4 * len(faces) + 1):  # bounded: every split makes both halves smaller
        if not stack:
            break
        part = stack.pop()
        if not len(part):
            continue
        if len(part) <= max_triangles and len(np.unique(mesh.faces[part])) <= max_vertices:
            out.append(part)
            continue
        c = centroids[part]
        # cut so that one side holds whole buffers' worth of faces: fuller buffers, fewer borders
        k = -(-len(part) // max_triangles)  # buffers needed at least
        cut = max(1, min(len(part) - 1, (k // 2) * len(part) // k if k > 1 else len(part) // 2))
        # of the three axis-aligned cuts, keep the one that shares the fewest vertices
        best = None
        for axis in range(3):
            order = np.argpartition(c[:, axis], cut)
            lo, hi = part[order[:cut]], part[order[cut:]]
            shared = np.intersect1d(mesh.faces[lo], mesh.faces[hi]).size
            if best is None or shared < best[0]:
                best = (shared, lo, hi)
        stack.append(best[2])
        stack.append(best[1])
    return out


def face_components(mesh):
    """(n_faces,) int64: connected component of each face (faces sharing a vertex connect)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n_f, n_v = mesh.n_faces, mesh.n_verts
    rows = np.repeat(np.arange(n_f), 3)
    graph = coo_matrix((np.ones(3 * n_f, np.int8), (rows, n_f + mesh.faces.reshape(-1))), shape=(n_f + n_v,) * 2)
    _, label = connected_components(graph, directed=False)
    return label[:n_f].astype(np.int64)


def partition_faces(mesh, max_triangles=20000, max_vertices=65535):
    """Face index arrays, one per buffer; together they hold every face exactly once.

    Connected components that fit a buffer are kept whole (no vertex is duplicated for
    them); larger ones are cut by recursive median bisection of face centroids. The pieces
    are then packed into buffers by bisection of their centroids, weighted by their face
    counts, so a buffer is spatially compact. Ordered along the bisection tree.
    """
    if max_triangles < 1 or max_vertices < 3:
        raise ValueError(f"max_triangles must be >= 1 and max_vertices >= 3, got {max_triangles}, {max_vertices}")
    if mesh.n_faces == 0:
        return []
    V, F = mesh.vertices, mesh.faces
    centroids = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
    comp = face_components(mesh)
    order = np.argsort(comp, kind="stable")
    starts = np.flatnonzero(np.r_[True, comp[order][1:] != comp[order][:-1]])
    groups = np.split(order, starts[1:])
    units = []
    for g in groups:
        if len(g) <= max_triangles and 3 * len(g) <= max_vertices or (
                len(g) <= max_triangles and len(np.unique(F[g])) <= max_vertices):
            units.append(g)
        else:
            units += _bisect(mesh, g, centroids, max_triangles, max_vertices)
    # pack the units: bisection of unit centroids, weighted by face counts
    sizes = np.array([len(u) for u in units])
    verts = np.array([len(np.unique(F[u])) for u in units])
    ucent = np.array([centroids[u].mean(axis=0) for u in units])
    out = []
    stack = [np.arange(len(units))]
    for _ in range(4 * len(units) + 1):
        if not stack:
            break
        idx = stack.pop()
        if sizes[idx].sum() <= max_triangles and verts[idx].sum() <= max_vertices:
            out.append(np.concatenate([units[i] for i in idx]))
            continue
        if len(idx) == 1:  # cannot happen: every unit fits; kept for safety
            out.append(units[idx[0]])
            continue
        axis = int(np.argmax(np.ptp(ucent[idx], axis=0)))
        idx = idx[np.argsort(ucent[idx, axis], kind="stable")]
        total = sizes[idx].sum()
        k = -(-int(total) // max_triangles)
        goal = (k // 2) * total / k if k > 1 else total / 2
        cut = int(np.clip(np.searchsorted(np.cumsum(sizes[idx]), goal), 1, len(idx) - 1))
        stack.append(idx[cut:])
        stack.append(idx[:cut])
    return out


def material_groups(mesh, max_triangles=20000, max_vertices=65535):
    """:func:`partition_faces` within each texture atlas's faces (untextured faces first):
    a buffer draws with one material."""
    fm = mesh.face_material()
    kinds = np.unique(fm)
    if len(kinds) < 2:
        return partition_faces(mesh, max_triangles, max_vertices)
    out = []
    for k in kinds:
        sub, face_src, _ = mesh.submesh(fm == k)
        out += [face_src[g] for g in partition_faces(sub, max_triangles, max_vertices)]
    return out


def _rotation_key(F):
    """(n, 3): each triangle's corners rotated to start at its smallest index (cyclic order kept)."""
    F = np.asarray(F)
    r = np.argmin(F, axis=1)
    j = (np.arange(3)[None, :] + r[:, None]) % 3
    return np.take_along_axis(F, j, axis=1)


def _optimise(sub):
    """Vertex-cache then vertex-fetch order for one buffer; returns (face_order, vert_order)."""
    import meshoptimizer

    idx = sub.faces.astype(np.uint32).reshape(-1)
    opt = np.empty_like(idx)
    meshoptimizer.optimize_vertex_cache(opt, idx, len(idx), sub.n_verts)
    tri = opt.reshape(-1, 3).astype(np.int64)
    # which input face each output triangle is (meshoptimizer reorders, it may rotate a
    # triangle, never flip it): keyed by the rotation that starts at the smallest index, so a
    # face and its flipped twin (the same corners, the other winding) are told apart
    key_in = _rotation_key(sub.faces)
    key_out = _rotation_key(tri)
    order_in = np.lexsort(key_in.T[::-1])
    order_out = np.lexsort(key_out.T[::-1])
    face_order = np.empty(len(tri), np.int64)
    face_order[order_out] = order_in  # duplicate faces pair off in order
    remap = np.empty(sub.n_verts, np.uint32)
    n_used = meshoptimizer.optimize_vertex_fetch_remap(remap, opt, len(opt), sub.n_verts)
    vert_order = np.empty(n_used, np.int64)
    vert_order[remap.astype(np.int64)[: sub.n_verts][remap < n_used]] = np.flatnonzero(remap < n_used)
    return face_order, vert_order, remap.astype(np.int64)[tri]


def make_buffers(mesh, max_triangles=20000, max_vertices=65535, normals=None):
    """Partition ``mesh`` into :class:`Buffer` objects; returns ``(buffers, report)``.

    The input is not modified. ``normals`` (n_verts, 3) are computed if None.
    """
    t0 = time.perf_counter()
    if max_vertices > 65535:
        raise ValueError(f"max_vertices must be <= 65535 for 16-bit indices, got {max_vertices}")
    if normals is None:
        normals = vertex_normals(mesh.vertices, mesh.faces)
    groups = material_groups(mesh, max_triangles, max_vertices)
    buffers = []
    for k, faces in enumerate(groups):
        mask = np.zeros(mesh.n_faces, bool)
        mask[faces] = True
        sub, face_src, vert_map = mesh.submesh(mask, name=f"buffer_{k:04d}")
        vert_src = np.flatnonzero(vert_map >= 0)  # new -> old (submesh keeps old order)
        face_order, vert_order, new_faces = _optimise(sub)
        albedo = None if sub.albedo is None else sub.albedo[vert_order]
        out = Mesh(sub.vertices[vert_order], new_faces, albedo, sub.name, **sub.texture_fields(vert_order))
        buffers.append(Buffer(out, face_src[face_order], vert_src[vert_order],
                              normals[vert_src[vert_order]].astype(np.float32)))
    used = len(np.unique(mesh.faces))
    total_v = sum(b.mesh.n_verts for b in buffers)
    report = {
        "stage": "buffers", "input_triangles": int(mesh.n_faces),
        "output_triangles": int(sum(b.mesh.n_faces for b in buffers)),
        "buffers": len(buffers), "max_triangles": int(max_triangles), "max_vertices": int(max_vertices),
        "largest_buffer_triangles": max((b.mesh.n_faces for b in buffers), default=0),
        "largest_buffer_vertices": max((b.mesh.n_verts for b in buffers), default=0),
        "input_vertices_used": int(used), "output_vertices": int(total_v),
        "vertex_duplication": round((total_v - used) / used, 6) if used else 0.0,
        "textured_buffers": sum(1 for b in buffers if b.mesh.textured),
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return buffers, report


def acmr(faces, cache_size=16):
    """Average cache miss ratio (misses per triangle) of a FIFO post-transform cache."""
    cache, misses = [], 0
    for v in np.asarray(faces).reshape(-1):
        if v not in cache:
            misses += 1
            cache.append(v)
            if len(cache) > cache_size:
                cache.pop(0)
    return misses / max(len(faces), 1)
