"""``lod``: distance-banded static level of detail around the room (seed system's
"multiresolution": geometry simplified to what the windows can show).

The faces are banded by their nearest corner's distance to the room box (limits doubling from
``first_band``); each band is simplified with meshoptimizer to an absolute geometric error
of ``pixel_error`` window pixels seen from the room point nearest to the band, with its
border locked, so seams between bands (and the input's own boundaries) stay exactly as they
were: no cracks. Albedo and normals weigh in the error (``simplify_with_attributes``).
Meshoptimizer only removes vertices, so kept vertices keep their position and attributes.
"""

import time

import numpy as np

from .colour import DEFAULT_ALBEDO
from .mesh import Mesh
from .normals import vertex_normals


def room_distance(points, box):
    """(n,) float64 [m]: Euclidean distance from ``points`` (n, 3) to the room box (0 inside)."""
    p = np.asarray(points, np.float64)
    a = np.subtract(np.asarray(box.min, np.float64), p)
    b = np.subtract(p, np.asarray(box.max, np.float64))
    np.maximum(a, b, out=a)
    np.maximum(a, 0.0, out=a)
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def face_room_distance(mesh, box):
    """(n_faces,) float64 [m]: distance from the room box to each face's nearest corner
    (a lower bound of the face's distance, so a face is banded where its error budget is
    the smaller)."""
    dv = room_distance(mesh.vertices, box)
    F = mesh.faces
    return np.minimum(np.minimum(dv[F[:, 0]], dv[F[:, 1]]), dv[F[:, 2]])


def pixel_angle(box, windows):
    """float [rad]: the smallest angle one window pixel subtends from any eye in the box.

    A pixel of pitch p at distance D subtends about p / D; D is at most the distance from
    the farthest box corner to the farthest window corner, so this angle is a lower bound.
    """
    angles = []
    for w in windows:
        pitch = min(w.width / w.pixels[0], w.height / w.pixels[1])
        far = max(float(np.linalg.norm(c - e)) for c in w.corners() for e in box.corners())
        angles.append(pitch / far)
    return min(angles)


def band_limits(max_distance, first_band=10.0, ratio=2.0):
    """(n_bands + 1,) float64 [m]: 0, first, first*ratio, ... up to past ``max_distance``."""
    limits = [0.0, first_band]
    for _ in range(64):
        if limits[-1] > max_distance:
            break
        limits.append(limits[-1] * ratio)
    limits[-1] = np.inf
    return np.array(limits)


def _simplify(V32, F, attrs, weights, target_error, lock):
    """One band through meshoptimizer, on the band's own vertices only (its cost then
    scales with the band, not with the whole mesh); returns faces in the original indices."""
    import meshoptimizer

    from .meshopt import simplify

    used = np.zeros(len(V32), bool)
    used[F.reshape(-1)] = True
    keep = np.flatnonzero(used)
    local = np.cumsum(used) - 1  # old -> new for used vertices
    options = meshoptimizer.SIMPLIFY_ERROR_ABSOLUTE | meshoptimizer.SIMPLIFY_LOCK_BORDER
    faces, _ = simplify(local[F], V32[keep], target_error, attrs[keep], weights,
                        None if lock is None else lock[keep], options)
    return keep[faces]


def simplify_bands(mesh, box, windows, pixel_error=1.0, first_band=10.0, normals=None,
                   enforce=False, max_tightenings=6):
    """Simplify every band of ``mesh``; returns ``(faces, band_of_face, bands)``.

    ``faces`` (n_out, 3) int64 index ``mesh.vertices``; ``bands`` is a list of dicts with
    the band's distance range, target error and triangle counts.
    """
    theta = pixel_angle(box, windows)
    V = mesh.vertices
    dist = face_room_distance(mesh, box)
    limits = band_limits(float(dist.max()) if len(dist) else 0.0, first_band)
    face_band = np.searchsorted(limits, dist, side="right") - 1
    if normals is None:
        normals = vertex_normals(mesh.vertices, mesh.faces)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0)) if len(V) else np.zeros(3)
    V32 = np.ascontiguousarray(V - centre, dtype=np.float32)  # float32 near the origin: 10^6 m safe
    albedo = mesh.albedo if mesh.albedo is not None else np.full((mesh.n_verts, 3), DEFAULT_ALBEDO, np.float32)
    attrs = np.ascontiguousarray(np.hstack([albedo, normals]).astype(np.float32))
    out, out_band, bands = [], [], []
    for b in range(len(limits) - 1):
        sel = face_band == b
        if not sel.any():
            continue
        F = mesh.faces[sel]
        error = pixel_error * theta * limits[b]
        # attribute weights: an albedo step of 0.05 or a normal turn of 0.25 rad costs as much
        # as the band's geometric budget
        weights = np.array([error / 0.05] * 3 + [error / 0.25] * 3, np.float32)
        entry = {"band": b, "distance_m": [float(limits[b]), float(limits[b + 1])],
                 "target_error_m": float(error), "triangles_in": int(len(F))}
        G, used_error, h = F, 0.0, None
        if error > 0:
            # meshoptimizer's error is the root of an area-weighted quadric (a weighted RMS of
            # distances to the original planes), not a bound on the Hausdorff distance, which
            # runs 2-10x over it next to small, strongly curved parts (a coarse echinus): with
            # ``enforce``, scale the error given to it by bound / measured until the measured
            # two-sided Hausdorff distance fits
            trial = error
            if enforce:
                band_in = _compact(mesh.vertices, F)
            for k in range(max_tightenings + 1):
                G = _simplify(V32, F, attrs, weights, trial, None)
                used_error = trial
                if len(G) == len(F):  # nothing collapsed: keep the band as it was
                    G, h = F, ((0.0, 0.0, 0.0, 0.0) if enforce else None)
                    break
                if not enforce:
                    break
                h = hausdorff(band_in, _compact(mesh.vertices, G))
                measured = max(h[0], h[1])
                if measured <= error:
                    break
                trial *= min(0.5, 0.9 * error / measured) if k >= 2 else 0.9 * error / measured
            else:
                G, used_error, h = F, 0.0, (0.0, 0.0, 0.0, 0.0)  # no simplification meets the bound
        entry.update({"simplifier_error_m": float(used_error), "triangles_out": int(len(G))})
        if h is not None:
            entry["_hausdorff"] = h
        out.append(G)
        out_band.append(np.full(len(G), b))
        bands.append(entry)
    faces = np.concatenate(out) if out else np.zeros((0, 3), np.int64)
    return faces, np.concatenate(out_band) if out_band else np.zeros(0, int), bands, face_band, theta


def _compact(vertices, faces):
    """A Mesh of ``faces`` holding only the vertices they use."""
    return Mesh(vertices, faces).submesh(np.ones(len(faces), bool))[0]


def hausdorff(a, b, samples=200_000):
    """Two-sided sampled Hausdorff distance [m] between meshes ``a`` and ``b`` (pymeshlab).

    Returns (a_to_b_max, b_to_a_max, a_to_b_mean, b_to_a_mean).
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(a.vertices, a.faces))
    ms.add_mesh(pymeshlab.Mesh(b.vertices, b.faces))
    n_a = int(min(samples, max(a.n_verts, 1000)))
    n_b = int(min(samples, max(b.n_verts, 1000)))
    ab = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleface=True, samplenum=n_a)
    ba = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, samplevert=True, sampleface=True, samplenum=n_b)
    return ab["max"], ba["max"], ab["mean"], ba["mean"]


def lod(mesh, box, windows, pixel_error=1.0, budget=None, first_band=10.0, measure=True, enforce=True):
    """Banded simplification of ``mesh``; returns ``(mesh_out, face_src, vert_map, report)``.

    ``budget`` : int or None — fit this many triangles in all by one pixel error shared by all
    bands (equal projected error), found by bisection.
    ``enforce`` : bool — keep each band's measured Hausdorff distance within its pixel error
    (meshoptimizer's own error estimate is not a Hausdorff bound); with a budget, the bound
    is the budget's pixel error and the count is fitted without it.
    ``face_src`` maps each output face to the input face of its band with the nearest
    centroid; ``vert_map`` maps input vertices to output ones (-1 where dropped).
    """
    t0 = time.perf_counter()
    normals = vertex_normals(mesh.vertices, mesh.faces)
    def run(px, strict=False):
        return simplify_bands(mesh, box, windows, px, first_band, normals, enforce=strict)

    fitted = None
    t_simplify = time.perf_counter()
    if budget is not None:
        lo, hi = 1e-3, 1e4  # pixels
        best = None
        for _ in range(24):
            mid = float(np.sqrt(lo * hi))
            faces, fb, bands, face_band, theta = run(mid)
            if len(faces) > budget:
                lo = mid
            else:
                hi = mid
                best = (mid, faces, fb, bands, face_band, theta)
            if hi / lo < 1.02:
                break
        if best is None:
            best = (mid, faces, fb, bands, face_band, theta)
        fitted, faces, fb, bands, face_band, theta = best
        pixel_error = fitted
    else:
        faces, fb, bands, face_band, theta = run(pixel_error, enforce)
    t_simplify = time.perf_counter() - t_simplify

    used = np.unique(faces)
    vert_map = np.full(mesh.n_verts, -1, np.int64)
    vert_map[used] = np.arange(len(used))
    albedo = None if mesh.albedo is None else mesh.albedo[used]
    out = Mesh(mesh.vertices[used], vert_map[faces], albedo, f"{mesh.name} (lod)")

    from scipy.spatial import cKDTree

    face_src = np.empty(len(faces), np.int64)
    c_in = mesh.triangles().mean(axis=1)
    c_out = out.triangles().mean(axis=1)
    for b in np.unique(fb):
        src = np.flatnonzero(face_band == b)
        _, k = cKDTree(c_in[src]).query(c_out[fb == b])
        face_src[fb == b] = src[k]

    if measure:
        for entry in bands:
            b = entry["band"]
            a, _, _ = mesh.submesh(face_band == b)
            s, _, _ = out.submesh(fb == b)
            if "_hausdorff" in entry:
                h = entry.pop("_hausdorff")
            elif entry["triangles_out"] == entry["triangles_in"]:
                h = (0.0, 0.0, 0.0, 0.0)
            else:
                h = hausdorff(a, s)
            near = entry["distance_m"][0]
            px = theta * near
            entry.update({"hausdorff_m": float(max(h[0], h[1])), "hausdorff_in_to_out_m": float(h[0]),
                          "hausdorff_out_to_in_m": float(h[1]), "mean_distance_m": float(max(h[2], h[3])),
                          "hausdorff_px": float(max(h[0], h[1]) / px) if px > 0 else (0.0 if max(h[0], h[1]) == 0 else None)})
    for entry in bands:
        entry.pop("_hausdorff", None)
    report = {"stage": "lod", "enforced": bool(enforce and budget is None), "input_triangles": int(mesh.n_faces), "output_triangles": int(out.n_faces),
              "pixel_error": float(pixel_error), "budget": budget, "pixel_angle_rad": float(theta),
              "bands": bands, "simplify_seconds": round(t_simplify, 3),
              "seconds": round(time.perf_counter() - t0, 3)}
    return out, face_src, vert_map, report


def new_boundary_edges(mesh_in, mesh_out, decimals=9):
    """(n, 2, 3) float64: boundary edges of ``mesh_out`` that are not boundary edges of
    ``mesh_in``, compared by vertex positions (rounded to ``decimals``). Empty = crack-free."""
    from .geometry import boundary_edges

    def canon(mesh):
        P = np.round(mesh.vertices[boundary_edges(mesh.faces)], decimals)  # (n, 2, 3)
        d = P[:, 0] - P[:, 1]
        first = np.argmax(d != 0, axis=1)
        a_first = d[np.arange(len(d)), first] <= 0  # a <= b lexicographically
        lo = np.where(a_first[:, None], P[:, 0], P[:, 1])
        hi = np.where(a_first[:, None], P[:, 1], P[:, 0])
        return P, np.concatenate([lo, hi], axis=1)

    _, key_in = canon(mesh_in)
    P_out, key_out = canon(mesh_out)
    known = {tuple(r) for r in key_in.tolist()}
    extra = [i for i, r in enumerate(key_out.tolist()) if tuple(r) not in known]
    return P_out[extra]
