"""Per-vertex SH transfer: cosine-weighted sky visibility projected on the SH basis, plus
diffuse interreflections (Sloan, Kautz, Snyder, "Precomputed Radiance Transfer", SIGGRAPH
2002, section 5).

T_i = ∫ V(ω) max(0, n·ω) Y_i(ω) dω, estimated with N stratified cosine-weighted rays as
(π / N) Σ_k V_k Y_i(ω_k). A bounce adds, for every ray that hits a front face h,
(1 / N) Σ_k ρ(h) T(h) with T(h) the previous bounce's transfer interpolated at the hit
(barycentrics). Each ray is cast once: its hit (triangle, barycentrics, albedo there) is
kept as one row of a sparse matrix M (n_verts x n_verts), so a bounce is T_next = M T.
ρ is the albedo's luminance: the transfer is one value per coefficient (the shader
multiplies by the RGB albedo of the receiving vertex).
"""

import math
import time

import numpy as np

from meshprep.core import tolerance
from meshprep.core.colour import DEFAULT_ALBEDO, REC709_Y
from meshprep.sky import sh


def stratified_cosine(n_rays, rng):
    """(s*s, 3) float64 local directions (z up), one per stratum of an s x s grid, s = round(sqrt(n))."""
    s = max(1, int(round(math.sqrt(n_rays))))
    i, j = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
    u1 = (i.reshape(-1) + rng.random(s * s)) / s
    u2 = (j.reshape(-1) + rng.random(s * s)) / s
    r = np.sqrt(u1)
    phi = 2 * math.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.clip(1 - u1, 0, 1))], axis=1)


def check_transfer_memory(n_verts, transfer_rays):
    """Refuse a transfer bake whose interreflection matrix (up to three weights, float64 and
    an int32 column, per ray) would not fit in memory (:func:`meshprep.infra.limits.check_memory`)."""
    from meshprep.infra.limits import check_memory

    R = max(1, int(round(math.sqrt(transfer_rays)))) ** 2
    check_memory(n_verts * R * 3 * 12, f"--transfer-rays {transfer_rays} on {n_verts:,} vertices",
                 "lower --transfer-rays")


def tangent_frames(normals):
    """(n, 3, 3) float64: rows tangent, bitangent, normal for unit ``normals`` (n, 3)."""
    N = np.asarray(normals, np.float64)
    helper = np.where(np.abs(N[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    T = np.cross(helper, N)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    B = np.cross(N, T)
    return np.stack([T, B, N], axis=1)


def _face_normals(V, F):
    tri = V[F]
    return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])


def transfer_block(ctx, rays, start, stop, angles):
    """One block of :func:`sh_transfer`'s first pass: vertices ``start:stop``, their random
    turns ``angles``. Returns (T0 (B, n_coef) float64, the block's rows of the bounce matrix
    (CSR), rays to the sky, rays meeting a back face). ``ctx`` holds the mesh (V, N, F), the
    albedo's luminance, the stratified directions, the offset and the order — and, built once
    by the caller, ``face_n`` and ``frames``."""
    from scipy import sparse

    V, N, F, rho, local = ctx["V"], ctx["N"], ctx["F"], ctx["rho"], ctx["local"]
    face_n, frames, offset, order = ctx["face_n"], ctx["frames"], ctx["offset"], ctx["order"]
    R = len(local)
    sl = slice(start, stop)
    B = stop - start
    c, si = np.cos(angles)[:, None], np.sin(angles)[:, None]
    lx = local[None, :, 0] * c - local[None, :, 1] * si
    ly = local[None, :, 0] * si + local[None, :, 1] * c
    fr = frames[sl]
    dirs = (lx[..., None] * fr[:, None, 0] + ly[..., None] * fr[:, None, 1]
            + local[None, :, 2, None] * fr[:, None, 2])  # (B, R, 3)
    origins = np.repeat(V[sl] + offset * N[sl], R, axis=0)
    hit = rays.first_hits(origins, dirs.reshape(-1, 3))
    sky = ~hit["hit"].reshape(B, R)
    Y = sh.basis(dirs, order)  # (B, R, n_coef)
    T0 = (math.pi / R) * np.einsum("br,brk->bk", sky, Y)
    # rays that reach a front face of this mesh carry light back from it
    ok = hit["hit"] & (hit["geom"] == 0)
    prim = hit["prim"]
    ok[ok] &= np.einsum("ij,ij->i", face_n[prim[ok]], dirs.reshape(-1, 3)[ok]) < 0
    n_sky = int(sky.sum())
    n_back = int((hit["hit"] & (hit["geom"] == 0)).sum() - ok.sum())
    rows = np.repeat(np.arange(B), R)[ok]
    u, v = hit["u"][ok], hit["v"][ok]
    w = np.stack([1 - u - v, u, v], axis=1)  # (n_ok, 3)
    corners = F[prim[ok]]  # (n_ok, 3)
    rho_hit = (w * rho[corners]).sum(axis=1)
    M = sparse.coo_matrix(((w * (rho_hit / R)[:, None]).reshape(-1), (np.repeat(rows, 3), corners.reshape(-1))),
                          shape=(B, len(V))).tocsr()
    return T0, M, n_sky, n_back


def sh_transfer(vertices, normals, faces, albedo, rays, order=1, transfer_rays=256, bounces=4, seed=0, offset=None,
                block=4096, map_blocks=None, keep_matrix=False):
    """Transfer coefficients (n_verts, n_coef) float32 and a report.

    ``rays`` is a facade over the mesh itself (geometry 0 = ``faces``): its hits are where
    interreflected light comes from. ``albedo`` (n_verts, 3) [0, 1] or None (:data:`~meshprep.core.colour.DEFAULT_ALBEDO`).
    ``map_blocks(context, jobs)``, where given, runs :func:`transfer_block` for every job
    elsewhere (a cluster: :func:`meshprep.bake.tasks.transfer_blocks`) and returns the results in
    job order; ``rays`` is then only asked for its ``extent``. The random numbers are drawn
    here, once, in the order the blocks use them, so the result does not depend on where the
    blocks run. ``keep_matrix``: return the bounce matrix M too (for the bounced sunlight,
    :mod:`meshprep.bake.sunbounce`), as a third value.
    """
    t0 = time.perf_counter()
    V = np.asarray(vertices, np.float64)
    N = np.asarray(normals, np.float64)
    F = np.asarray(faces, np.int64)
    rho = (np.full(len(V), float(REC709_Y @ DEFAULT_ALBEDO)) if albedo is None else np.asarray(albedo, np.float64) @ REC709_Y)
    rng = np.random.default_rng(seed)
    check_transfer_memory(len(V), transfer_rays)
    local = stratified_cosine(transfer_rays, rng)  # (R, 3): transfer_rays rounded to a square
    R = len(local)
    if offset is None:
        offset = tolerance.transfer_offset(rays.extent if hasattr(rays, "extent") else float(np.ptp(V, axis=0).max()))
    from scipy import sparse

    # a random turn about the normal per vertex decorrelates neighbours' strata (drawn in block order)
    angles = rng.random(len(V)) * 2 * math.pi
    context = {"V": V, "N": N, "F": F, "rho": rho, "local": local, "offset": float(offset), "order": order}
    jobs = [(s, min(s + block, len(V)), angles[s:min(s + block, len(V))]) for s in range(0, len(V), block)]
    if map_blocks is None:
        context["face_n"], context["frames"] = _face_normals(V, F), tangent_frames(N)
        results = [transfer_block(context, rays, *job) for job in jobs]
    else:
        results = map_blocks(context, jobs)
    T0 = np.concatenate([r[0] for r in results]) if results else np.zeros((0, sh.n_coefficients(order)))
    blocks = [r[1] for r in results]
    n_sky = sum(r[2] for r in results)
    n_back = sum(r[3] for r in results)
    M = sparse.vstack(blocks, format="csr") if blocks else sparse.csr_matrix((len(V), len(V)))
    first = time.perf_counter() - t0
    total = T0.copy()
    prev = T0
    changes = []
    ref = float(np.abs(T0).sum()) or 1.0
    for b in range(bounces):
        prev = M @ prev
        total += prev
        changes.append(round(float(np.abs(prev).sum()) / ref, 6))
    n_all = len(V) * R
    seconds = time.perf_counter() - t0
    report = {"transfer_rays_per_vertex": int(R), "transfer_rays": int(R * len(V)), "bounces": int(bounces),
              "bounce_change": changes, "sky_fraction": round(n_sky / n_all, 6) if n_all else 0.0,
              "back_face_fraction": round(n_back / n_all, 6) if n_all else 0.0, "bounce_matrix_nonzeros": int(M.nnz), "transfer_first_pass_seconds": round(first, 3),
              "transfer_seconds": round(seconds, 3), "sh_order": order}
    if keep_matrix:
        return total.astype(np.float32), report, M
    return total.astype(np.float32), report
