"""Refinement where the light changes: split the edges across which the baked direct light
differs most over the day, within a triangle budget, before the bake.

Per-vertex shading interpolates the light linearly across a face, so a shadow edge that
crosses a large face is smeared over it, and a column's sunlit and shaded sides blend along
the edges between them. The faces that carry most of that error are the ones whose corners
see different direct sunlight at some steps. With D_v(t) = b_v(t) · max(0, n_v · l_t) · Y(E_t)
(Y the luminance of the sun's irradiance), the *predicted error* of a face is its area times
the day's mean range of D over its corners,

    e(f) = A_f · mean_t ( max_corners D(t) − min_corners D(t) ),

the smear a linear interpolation spreads over it (a face whose corners agree at every step has
none), and an edge's score is the day's mean |D_a − D_b| times the area of the faces beside it.
Each round: the shadow bits of the current mesh (one shadow ray a vertex and step), the score
of every edge, the highest-scoring edges split at their midpoints until the round's share of
the budget is used, the faces around them cut conformingly (a face with one split edge into
two, with two into three, with three into four: no T-junctions, no cracks), the new vertices'
albedo and texture coordinates the midpoints'. The predicted error, summed over the faces, is
reported before and after; the bake then shades the refined mesh like any other.
"""

import time

import numpy as np

from ..colour import REC709_Y
from ..mesh import Mesh
from ..normals import vertex_normals


def edges_of(faces):
    """(n_edges, 2) int64 unique edges (low, high) and (n_faces, 3) the edge of each corner's
    outgoing side (edge k of a face joins corners k and k + 1)."""
    F = np.asarray(faces, np.int64)
    e = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    e.sort(axis=1)
    edges, inverse = np.unique(e, axis=0, return_inverse=True)
    return edges, inverse.reshape(-1, 3)


def direct_light(normals, bits, sun_dirs, sun_lum):
    """(n, steps) float32: each vertex's direct sunlight per step, b · max(0, n·l) · Y(E) (the
    bounced sunlight's direct term, :func:`meshprep.shading.sunbounce.direct_light`, times the
    sun's luminance)."""
    from .sunbounce import direct_light as per_unit

    return (per_unit(normals, sun_dirs, bits) * np.asarray(sun_lum, np.float64)[None]).astype(np.float32)


def _areas(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def face_errors(vertices, faces, D):
    """(n_faces,) float64: the predicted error A_f · mean_t (max − min of D over the corners)."""
    F = np.asarray(faces, np.int64)
    out = np.empty(len(F))
    for s in range(0, len(F), 65536):  # bounded temporaries
        d = D[F[s:s + 65536]]  # (b, 3, steps)
        out[s:s + 65536] = (d.max(axis=1) - d.min(axis=1)).mean(axis=1)
    return _areas(vertices, F) * out


def edge_scores(vertices, faces, edges, face_edges, D):
    """(n_edges,) float64: mean_t |D_a − D_b| times the area of the faces beside the edge."""
    jump = np.empty(len(edges))
    for s in range(0, len(edges), 65536):
        e = edges[s:s + 65536]
        jump[s:s + 65536] = np.abs(D[e[:, 0]] - D[e[:, 1]]).mean(axis=1)
    beside = np.bincount(face_edges.ravel(), np.repeat(_areas(vertices, np.asarray(faces, np.int64)), 3),
                         minlength=len(edges))
    return jump * beside


def split_edges(mesh, split, edges, face_edges):
    """The mesh with the edges ``split`` (bool per edge) cut at their midpoints and every face
    around them cut conformingly; returns (mesh, new vertices)."""
    F = mesh.faces
    n = mesh.n_verts
    chosen = np.flatnonzero(split)
    mid = np.full(len(edges), -1, np.int64)
    mid[chosen] = n + np.arange(len(chosen))
    a, b = edges[chosen, 0], edges[chosen, 1]
    V = np.vstack([mesh.vertices, 0.5 * (mesh.vertices[a] + mesh.vertices[b])])
    albedo = None if mesh.albedo is None else np.vstack([mesh.albedo, 0.5 * (mesh.albedo[a] + mesh.albedo[b])])
    fields = {}
    if mesh.uv is not None:
        fields = {"uv": np.vstack([mesh.uv, 0.5 * (mesh.uv[a] + mesh.uv[b])]),
                  "material": np.concatenate([mesh.material, mesh.material[a]]), "textures": mesh.textures}
    M = mid[face_edges]  # (n_faces, 3): the midpoint on each side, -1 where not split
    count = (M >= 0).sum(axis=1)
    out = [F[count == 0]]
    # one split side: rotate it to side 0 (corners k, k+1), then (c0, m, c2), (m, c1, c2)
    for k in range(3):
        sel = (count == 1) & (M[:, k] >= 0)
        if sel.any():
            c = np.roll(F[sel], -k, axis=1)
            m = M[sel, k]
            out += [np.stack([c[:, 0], m, c[:, 2]], 1), np.stack([m, c[:, 1], c[:, 2]], 1)]
    # two split sides: rotate the unsplit one to side 2 (corners 2, 0); then sides 0 and 1 hold m0, m1
    for k in range(3):
        sel = (count == 2) & (M[:, (k + 2) % 3] < 0)
        if sel.any():
            c = np.roll(F[sel], -k, axis=1)
            m = np.roll(M[sel], -k, axis=1)
            out += [np.stack([c[:, 0], m[:, 0], m[:, 1]], 1), np.stack([c[:, 0], m[:, 1], c[:, 2]], 1),
                    np.stack([m[:, 0], c[:, 1], m[:, 1]], 1)]
    sel = count == 3
    if sel.any():
        c, m = F[sel], M[sel]
        out += [np.stack([c[:, 0], m[:, 0], m[:, 2]], 1), np.stack([m[:, 0], c[:, 1], m[:, 1]], 1),
                np.stack([m[:, 2], m[:, 1], c[:, 2]], 1), np.stack([m[:, 0], m[:, 1], m[:, 2]], 1)]
    faces = np.concatenate(out)
    return Mesh(V, faces, albedo, mesh.name, dict(mesh.meta), **fields), len(chosen)


def refine(mesh, sun_dirs, sun_rgb, cast, budget=0.2, rounds=3, min_length=0.005, progress=None):
    """Refine ``mesh`` where its direct light changes: at most ``budget`` × its faces added.

    Parameters
    ----------
    mesh : Mesh; sun_dirs (steps, 3), sun_rgb (steps, 3) — the shadow steps' sun
    cast : callable (vertices, normals) -> (n, steps) bool shadow bits against the occluders
    budget : float — the faces that may be added, as a share of the mesh's
    rounds : int — rounds of bits, jumps and splits; the budget spread evenly over them
    min_length : float [m] — edges shorter than this are not split

    Returns (refined mesh, report).
    """
    t0 = time.perf_counter()
    sun_lum = np.asarray(sun_rgb, np.float64) @ REC709_Y
    limit = int(budget * mesh.n_faces)
    before_faces = mesh.n_faces
    added, history, predicted0 = 0, [], None
    bits = None
    for r in range(max(1, int(rounds))):
        normals = vertex_normals(mesh.vertices, mesh.faces)
        new = bits.shape[0] if bits is not None else 0
        fresh = cast(mesh.vertices[new:], normals[new:])  # the bits of the vertices not yet cast
        bits = fresh if bits is None else np.vstack([bits, fresh])
        D = direct_light(normals, bits, sun_dirs, sun_lum)
        edges, face_edges = edges_of(mesh.faces)
        j = edge_scores(mesh.vertices, mesh.faces, edges, face_edges, D)
        total = float(face_errors(mesh.vertices, mesh.faces, D).sum())
        if predicted0 is None:
            predicted0 = total
        room = (limit - added) // max(1, int(rounds) - r)
        length = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)
        cand = np.flatnonzero((j > 0) & (length >= 2 * min_length))
        if room <= 0 or not len(cand):
            history.append({"round": r + 1, "edges_split": 0, "faces": int(mesh.n_faces),
                            "predicted_error": round(total, 6)})
            break
        cand = cand[np.argsort(j[cand])[::-1]]
        # a split edge adds a face to each face around it (two inside a surface, one on a border)
        per_edge = np.bincount(face_edges.ravel(), minlength=len(edges))[cand]
        take = cand[np.cumsum(per_edge) <= room]
        split = np.zeros(len(edges), bool)
        split[take] = True
        faces_before = mesh.n_faces
        mesh, k = split_edges(mesh, split, edges, face_edges)
        added += mesh.n_faces - faces_before  # the new vertices' bits are cast next round
        history.append({"round": r + 1, "edges_split": int(k), "faces": int(mesh.n_faces),
                        "predicted_error_before": round(total, 6)})
    normals = vertex_normals(mesh.vertices, mesh.faces)
    new = bits.shape[0]
    bits = np.vstack([bits, cast(mesh.vertices[new:], normals[new:])]) if new < mesh.n_verts else bits
    after = float(face_errors(mesh.vertices, mesh.faces, direct_light(normals, bits, sun_dirs, sun_lum)).sum())
    return mesh, {"budget": float(budget), "rounds": history, "input_triangles": int(before_faces),
                  "output_triangles": int(mesh.n_faces), "triangles_added": int(mesh.n_faces - before_faces),
                  "vertices_added": int(sum(h["edges_split"] for h in history)),
                  "predicted_error_before": round(predicted0, 6), "predicted_error_after": round(after, 6),
                  "predicted_error_reduction": round(1 - after / predicted0, 6) if predicted0 else 0.0,
                  "min_edge_m": float(min_length), "seconds": round(time.perf_counter() - t0, 3)}
