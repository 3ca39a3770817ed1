"""lod of one mesh held in memory (:func:`lod`): the API, the ``--no-stream``, ``--budget``
and ``--no-enforce`` paths of the stage, the tests and the benchmarks.

There is one enforced lod: :func:`meshprep.lod.stream.lod_streamed`. A mesh in memory is
the one chunk of a :class:`~meshprep.lod.stream.ChunkStore` (its tiles cut by median planes
when it is read, :func:`~meshprep.lod.bands.tiles`), so the tiles, their enforcement, the
seam pass and the check where seam pieces meet are the streamed path's, line for line. Not
enforced (``enforce=False``, or a ``budget``, whose count is fitted without the bound), the
bands are simplified by meshoptimizer alone (:func:`~meshprep.lod.bands.simplify_bands`, the
raw path), measured if asked.
"""

import time

import numpy as np

from meshprep.core.mesh import Mesh, weld
from meshprep.core.normals import vertex_normals
from meshprep.lod.bands import (
    TILE_FACES,
    band_limits,
    face_room_distance,
    hausdorff_in_pixels,
    simplify_bands,
)


def lod(mesh, box, windows, pixel_error=1.0, budget=None, first_band=10.0, measure=True, enforce=True,
        threads=None, tasks=None, max_faces=TILE_FACES):
    """Banded simplification of ``mesh``; returns ``(mesh_out, face_src, vert_map, report)``.

    ``budget`` : int or None — fit this many triangles in all by one pixel error shared by all
    bands (equal projected error), found by bisection; not enforced (the bound is the
    budget's pixel error, measured with ``measure``).
    ``enforce`` : bool — keep each band's two-sided distance within its pixel error
    (meshoptimizer's own error estimate is not a Hausdorff bound): the streamed lod over the
    mesh as one chunk (:mod:`meshprep.lod.stream`); its report has the streamed path's
    figures (``stream``, ``new_boundary_edges``).
    ``measure`` : bool — measure each band's two-sided distance (it is measured anyway when
    enforced). ``threads`` : this many workers (default: every core; the result does not
    depend on it): enforced, worker processes for the tiles; otherwise threads for the
    tiles, and worker processes for measured bands.
    ``tasks`` : a :class:`meshprep.lod.tasks.PieceTasks` — the tiles as a cluster's tasks
    instead (the same result). ``max_faces``: the largest tile.
    ``face_src`` maps each output face to the input face of its band with the nearest
    centroid; ``vert_map`` maps input vertices to output ones (-1 where dropped; input
    vertices at one position, with the same texture coordinates and atlas, are one vertex).
    """
    t0 = time.perf_counter()
    dist = face_room_distance(mesh, box)
    face_band = np.searchsorted(band_limits(float(dist.max()) if len(dist) else 0.0, first_band), dist,
                                side="right") - 1
    if enforce and budget is None:
        out, vert_map, out_band, report = _enforced(mesh, box, windows, pixel_error, first_band, threads, tasks,
                                                    max_faces)
    else:
        out, vert_map, out_band, report = _raw(mesh, box, windows, pixel_error, budget, first_band, measure,
                                               threads, tasks, max_faces)
    face_src = _nearest_sources(mesh, out, out_band, face_band)
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return out, face_src, vert_map, report


def _enforced(mesh, box, windows, pixel_error, first_band, threads, tasks, max_faces):
    """The streamed lod over ``mesh`` welded, as one chunk; (mesh, vert_map, band of each
    output face, report)."""
    from meshprep.lod.stream import ChunkStore, lod_streamed

    welded, weld_map = weld(mesh)  # the store's own weld, made here to keep its map
    with ChunkStore(box, first_band, max_faces) as store:
        store.add("model", [welded])
        store.finish()
        if store.n_verts != welded.n_verts:  # a welded mesh welds to itself: one number a vertex
            raise RuntimeError(f"the store numbered {store.n_verts} vertices, the mesh has {welded.n_verts}")
        out, _, out_band, report, numbers = lod_streamed(store, windows, pixel_error, threads, tasks,
                                                         name=mesh.name, numbers=True)
    at = np.searchsorted(numbers, weld_map)
    hit = at < len(numbers)
    hit[hit] = numbers[at[hit]] == weld_map[hit]
    vert_map = np.where(hit, at, -1).astype(np.int64)
    return out, vert_map, out_band, report


def _raw(mesh, box, windows, pixel_error, budget, first_band, measure, threads, tasks, max_faces):
    """meshoptimizer alone, band by band (:func:`~meshprep.lod.bands.simplify_bands`), at
    ``pixel_error`` or at the one pixel error that fits ``budget`` (bisection); (mesh,
    vert_map, band of each output face, report)."""
    from meshprep.core.rays import resolve_threads

    normals = vertex_normals(mesh.vertices, mesh.faces)

    def run(px, measured=False):
        return simplify_bands(mesh, box, windows, px, first_band, normals, measure=measured, threads=threads,
                              max_faces=max_faces, runner=tasks)

    t_simplify = time.perf_counter()
    if budget is not None:
        lo, hi = 1e-3, 1e4  # pixels
        best = None
        for _ in range(24):
            mid = float(np.sqrt(lo * hi))
            faces, fb, bands, _, theta = run(mid)
            if len(faces) > budget:
                lo = mid
            else:
                hi = mid
                best = (mid, faces, fb, bands, theta)
            if hi / lo < 1.02:
                break
        if best is None:
            best = (mid, faces, fb, bands, theta)
        pixel_error = best[0]
        if measure:  # the fitted result, measured
            faces, fb, bands, _, theta = run(pixel_error, measured=True)
        else:
            _, faces, fb, bands, theta = best
    else:
        faces, fb, bands, _, theta = run(pixel_error, measure)
    t_simplify = time.perf_counter() - t_simplify

    used = np.unique(faces)
    vert_map = np.full(mesh.n_verts, -1, np.int64)
    vert_map[used] = np.arange(len(used))
    albedo = None if mesh.albedo is None else mesh.albedo[used]
    out = Mesh(mesh.vertices[used], vert_map[faces], albedo, f"{mesh.name} (lod)", **mesh.texture_fields(used))
    hausdorff_in_pixels(bands, theta)
    report = {"stage": "lod", "enforced": False, "input_triangles": int(mesh.n_faces),
              "output_triangles": int(out.n_faces),
              "triangles_at_target": int(sum(b.get("triangles_at_target", b["triangles_out"]) for b in bands)),
              "pixel_error": float(pixel_error), "budget": budget, "pixel_angle_rad": float(theta),
              "threads": resolve_threads(threads), "bands": bands, "simplify_seconds": round(t_simplify, 3)}
    if tasks is not None:
        report["cluster"] = tasks.report()
    return out, vert_map, fb, report


def _nearest_sources(mesh, out, out_band, face_band):
    """(n_out,) int64: each output face's input face of its band with the nearest centroid."""
    from scipy.spatial import cKDTree

    face_src = np.zeros(out.n_faces, np.int64)
    c_in = mesh.triangles().mean(axis=1)
    c_out = out.triangles().mean(axis=1)
    for b in np.unique(out_band):
        src = np.flatnonzero(face_band == b)
        if not len(src):
            continue
        _, k = cKDTree(c_in[src]).query(c_out[out_band == b])
        face_src[out_band == b] = src[k]
    return face_src
