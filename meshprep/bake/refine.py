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
two, with two into three (along the shorter diagonal), with three into four: no T-junctions, no cracks; the split that
``meshprep split`` subdivides filler with), the new vertices'
albedo and texture coordinates the midpoints'. The predicted error, summed over the faces, is
reported before and after; the bake then shades the refined mesh like any other.
"""

import time

import numpy as np

from meshprep.core import geometry
from meshprep.core.colour import REC709_Y
from meshprep.core.mesh import Mesh
from meshprep.core.normals import vertex_normals


def direct_light(normals, bits, sun_dirs, sun_lum):
    """(n, steps) float32: each vertex's direct sunlight per step, b · max(0, n·l) · Y(E) (the
    bounced sunlight's direct term, :func:`meshprep.bake.sunbounce.direct_light`, times the
    sun's luminance)."""
    from meshprep.bake.sunbounce import direct_light as per_unit

    return (per_unit(normals, sun_dirs, bits) * np.asarray(sun_lum, np.float64)[None]).astype(np.float32)


def face_errors(mesh, D):
    """(n_faces,) float64: the predicted error A_f · mean_t (max − min of D over the corners)."""
    F = mesh.faces
    out = np.empty(len(F))
    for s in range(0, len(F), 65536):  # bounded temporaries
        d = D[F[s:s + 65536]]  # (b, 3, steps)
        out[s:s + 65536] = (d.max(axis=1) - d.min(axis=1)).mean(axis=1)
    return mesh.face_areas() * out


def edge_scores(mesh, edges, face_edges, D):
    """(n_edges,) float64: mean_t |D_a − D_b| times the area of the faces beside the edge."""
    jump = np.empty(len(edges))
    for s in range(0, len(edges), 65536):
        e = edges[s:s + 65536]
        jump[s:s + 65536] = np.abs(D[e[:, 0]] - D[e[:, 1]]).mean(axis=1)
    beside = np.bincount(face_edges.ravel(), np.repeat(mesh.face_areas(), 3), minlength=len(edges))
    return jump * beside


def split_edges(mesh, split, edges, face_edges):
    """The mesh with the edges ``split`` (bool per edge) cut at their midpoints and every face
    around them cut conformingly (:func:`meshprep.core.geometry.split_edges`), the new vertices'
    albedo and texture coordinates the midpoints', their atlas their edge's; returns (mesh,
    new vertices)."""
    a, b = edges[split, 0], edges[split, 1]
    faces, _ = geometry.split_edges(mesh.vertices, mesh.faces, edges, face_edges, split)
    V = np.vstack([mesh.vertices, 0.5 * (mesh.vertices[a] + mesh.vertices[b])])
    albedo = None if mesh.albedo is None else np.vstack([mesh.albedo, 0.5 * (mesh.albedo[a] + mesh.albedo[b])])
    fields = {}
    if mesh.uv is not None:
        fields = {"uv": np.vstack([mesh.uv, 0.5 * (mesh.uv[a] + mesh.uv[b])]),
                  "material": np.concatenate([mesh.material, mesh.material[a]]), "textures": mesh.textures}
    return Mesh(V, faces, albedo, mesh.name, dict(mesh.meta), **fields), len(a)


def refine(mesh, sun_dirs, sun_rgb, cast, budget=0.2, rounds=3, min_length=0.005):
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
        edges, face_edges = geometry.unique_edges(mesh.faces)
        j = edge_scores(mesh, edges, face_edges, D)
        total = float(face_errors(mesh, D).sum())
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
    after = float(face_errors(mesh, direct_light(normals, bits, sun_dirs, sun_lum)).sum())
    return mesh, {"budget": float(budget), "rounds": history, "input_triangles": int(before_faces),
                  "output_triangles": int(mesh.n_faces), "triangles_added": int(mesh.n_faces - before_faces),
                  "vertices_added": int(sum(h["edges_split"] for h in history)),
                  "predicted_error_before": round(predicted0, 6), "predicted_error_after": round(after, 6),
                  "predicted_error_reduction": round(1 - after / predicted0, 6) if predicted0 else 0.0,
                  "min_edge_m": float(min_length), "seconds": round(time.perf_counter() - t0, 3)}
