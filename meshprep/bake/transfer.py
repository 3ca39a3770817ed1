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

import itertools
import math
import time

import numpy as np

from meshprep.core import tolerance
from meshprep.core.colour import DEFAULT_ALBEDO, REC709_Y
from meshprep.sky import sh


def stratified_cosine(n_rays, rng):
    """(s*s, 3) float64 local directions (z up), one per stratum of an s x s grid, s = round(sqrt(n))."""
    s = _square(n_rays)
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

    R = _square(transfer_rays) ** 2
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


def _square(n_rays):
    """The side s of :func:`stratified_cosine`'s s x s grid for ``n_rays``."""
    return max(1, int(round(math.sqrt(n_rays))))


#: the 24 orders of four groups over a 2 x 2 block of strata
_ORDERS = np.array(list(itertools.permutations(range(4))), np.int64)


def _mix(x):
    """splitmix64's finaliser on uint64 ``x`` (wrapping): well-spread bits from consecutive keys."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def stratum_groups(keys, n_rays):
    """(B, s*s) int64: each vertex's group (0-3) of each of :func:`stratified_cosine`'s strata.
    Every 2 x 2 block of the grid gives its four strata to the four groups in an order drawn per
    vertex and block (from the vertex's ``keys`` (B,) uint64), so that each group is a coarser
    stratified set over the whole hemisphere — one stratum in every block, at no fixed place in
    it (a fixed place would give a group always the lower ring of each pair: a bias wherever the
    light changes with elevation); the strata of an odd grid's last row and column go to groups
    drawn one by one. One group (all 0) where the grid is a single stratum."""
    s = _square(n_rays)
    keys = np.asarray(keys, np.uint64)
    if s < 2:
        return np.zeros((len(keys), s * s), np.int64)
    i, j = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
    i, j = i.reshape(-1), j.reshape(-1)
    h = s // 2 * 2
    inner = (i < h) & (j < h)
    block = np.where(inner, (i // 2) * (s // 2) + j // 2, s * s + i * s + j).astype(np.uint64)
    with np.errstate(over="ignore"):
        r = _mix(keys[:, None] * np.uint64(0x9E3779B97F4A7C15) + block[None] + np.uint64(1))
    sub = ((i % 2) * 2 + (j % 2))[None]
    in_block = _ORDERS[(r % np.uint64(24)).astype(np.int64), np.broadcast_to(sub, r.shape)]
    return np.where(inner[None], in_block, (r % np.uint64(4)).astype(np.int64))


GROUPS = 4  # the groups a vertex's rays fall in (the noise's estimate)


def transfer_block(ctx, rays, verts, angles, local, keys):
    """One block of :func:`sh_transfer`'s passes: the vertices ``verts`` (indices or a slice),
    their random turns ``angles`` and group keys ``keys`` (:func:`stratum_groups`), the
    directions ``local`` (R, 3). Returns (T0 by group (B, G, n_coef) float64, the block's rows of
    the bounce matrix by group (CSR, B * G rows: vertex b's group g is row b * G + g), each
    group's share of the vertex's rays (B, G), rays to the sky, rays meeting a back face). Summed
    over the groups they are the block's transfer and bounce rows; apart, each group is an
    estimate of its own (the noise, :func:`transfer_noise`). ``ctx`` holds the mesh (V, N, F),
    the albedo's luminance, the offset and the order — and, built once by the caller,
    ``face_n`` and ``frames``."""
    from scipy import sparse

    V, N, F, rho = ctx["V"], ctx["N"], ctx["F"], ctx["rho"]
    face_n, frames, offset, order = ctx["face_n"], ctx["frames"], ctx["offset"], ctx["order"]
    R = len(local)
    Vb, Nb, fr = V[verts], N[verts], frames[verts]
    B = len(Vb)
    group = stratum_groups(keys, R)  # (B, R)
    G = GROUPS if R >= 4 else 1
    c, si = np.cos(angles)[:, None], np.sin(angles)[:, None]
    lx = local[None, :, 0] * c - local[None, :, 1] * si
    ly = local[None, :, 0] * si + local[None, :, 1] * c
    dirs = (lx[..., None] * fr[:, None, 0] + ly[..., None] * fr[:, None, 1]
            + local[None, :, 2, None] * fr[:, None, 2])  # (B, R, 3)
    origins = np.repeat(Vb + offset * Nb, R, axis=0)
    hit = rays.first_hits(origins, dirs.reshape(-1, 3))
    sky = ~hit["hit"].reshape(B, R)
    Y = sh.basis(dirs, order)  # (B, R, n_coef)
    T0g = np.stack([(math.pi / R) * np.einsum("br,brk->bk", sky & (group == g), Y) for g in range(G)], axis=1)
    share = np.stack([(group == g).sum(axis=1) for g in range(G)], axis=1) / R
    # rays that reach a front face of this mesh carry light back from it
    ok = hit["hit"] & (hit["geom"] == 0)
    prim = hit["prim"]
    ok[ok] &= np.einsum("ij,ij->i", face_n[prim[ok]], dirs.reshape(-1, 3)[ok]) < 0
    n_sky = int(sky.sum())
    n_back = int((hit["hit"] & (hit["geom"] == 0)).sum() - ok.sum())
    rows = (np.repeat(np.arange(B), R) * G + group.reshape(-1))[ok]
    u, v = hit["u"][ok], hit["v"][ok]
    w = np.stack([1 - u - v, u, v], axis=1)  # (n_ok, 3)
    corners = F[prim[ok]]  # (n_ok, 3)
    rho_hit = (w * rho[corners]).sum(axis=1)
    Mg = sparse.coo_matrix(((w * (rho_hit / R)[:, None]).reshape(-1), (np.repeat(rows, 3), corners.reshape(-1))),
                           shape=(B * G, len(V))).tocsr()
    return T0g, Mg, share, n_sky, n_back


def _sum_groups(Mg, G):
    """The bounce rows summed over their G groups (rows b * G + g -> b): a vertex's G rows are
    consecutive, so the sum is the same arrays with one row a vertex (duplicates summed in
    place; ``Mg`` is left sharing them: drop it)."""
    from scipy import sparse

    M = sparse.csr_matrix((Mg.data, Mg.indices, Mg.indptr[::G].copy()), shape=(Mg.shape[0] // G, Mg.shape[1]))
    M.sum_duplicates()
    return M


def transfer_noise(T0g, Mg, T, weights, share):
    """The standard deviation of each vertex's sky irradiance ``T @ weights`` as estimated from
    the spread of its G groups of rays (``share`` (B, G): each group's share of the vertex's
    rays). A group's part of the sum (T0_g + M_g T, T the converged transfer at the hits) over
    its share is an estimate of its own; the whole is their share-weighted mean, whose variance
    is estimated by the pooled spread over G - 1. ``weights`` (n_coef,): a sky's SH (the day's
    mean luminance). The groups are coarser stratified sets than the whole: the estimate is an
    upper one where stratification pays (measured against two seeds in the tests). (B,)
    float64, nan with one group."""
    B, G, K = T0g.shape
    if G < 2:
        return np.full(B, np.nan)
    X = (T0g + (Mg @ T).reshape(B, G, K)) @ weights  # (B, G)
    e = X / np.maximum(share, 1e-12)  # each group's estimate
    mean = X.sum(axis=1)
    return np.sqrt((share * (e - mean[:, None]) ** 2).sum(axis=1) / (G - 1))


def uniform_sky(order):
    """The SH of a sky of radiance 1 everywhere: irradiance ``T @ uniform_sky(order)`` is the
    cosine-weighted visible sky plus its interreflections (pi where nothing is in the way)."""
    w = np.zeros(sh.n_coefficients(order))
    w[0] = math.sqrt(4 * math.pi)
    return w


def sh_transfer(vertices, normals, faces, albedo, rays, order=1, transfer_rays=256, bounces=4, seed=0, offset=None,
                block=4096, map_blocks=None, keep_matrix=False, adaptive=0.0, sky=None):
    """Transfer coefficients (n_verts, n_coef) float32 and a report.

    ``rays`` is a facade over the mesh itself (geometry 0 = ``faces``): its hits are where
    interreflected light comes from. ``albedo`` (n_verts, 3) [0, 1] or None (:data:`~meshprep.core.colour.DEFAULT_ALBEDO`).
    ``map_blocks(context, jobs)``, where given, runs :func:`transfer_block` for every job
    elsewhere (a cluster: :func:`meshprep.bake.tasks.transfer_blocks`) and returns the results in
    job order; ``rays`` is then only asked for its ``extent``. The random numbers are drawn
    here, once, in the order the blocks use them, so the result does not depend on where the
    blocks run. ``keep_matrix``: return the bounce matrix M too (for the bounced sunlight,
    :mod:`meshprep.bake.sunbounce`), as a third value.

    The noise: every vertex's rays fall in four groups (:func:`stratum_groups`) whose spread
    estimates the standard deviation of its sky irradiance under ``sky`` (SH (n_coef,), the
    day's mean luminance; default a uniform sky, :func:`uniform_sky`) — ``report["noise"]``
    and, per vertex, ``report["noise_per_vertex"]`` (popped by the caller that stores it; nan
    with fewer than four rays a vertex). ``adaptive`` (0 to 0.75): about that share of the
    ``transfer_rays`` x n_verts budget (the grids are squares) is held back from the first pass
    and cast again, about three times a vertex's first-pass rays, at the vertices whose
    estimated noise, averaged over their neighbours, is largest — no more rays in all than the
    uniform estimate; 0 is the uniform estimate.
    """
    t0 = time.perf_counter()
    V = np.asarray(vertices, np.float64)
    N = np.asarray(normals, np.float64)
    F = np.asarray(faces, np.int64)
    rho = (np.full(len(V), float(REC709_Y @ DEFAULT_ALBEDO)) if albedo is None else np.asarray(albedo, np.float64) @ REC709_Y)
    if not 0.0 <= adaptive <= 0.75:
        raise ValueError(f"adaptive {adaptive}: the share of the rays held back for the noisy vertices, 0 to 0.75")
    rng = np.random.default_rng(seed)
    check_transfer_memory(len(V), transfer_rays)
    n = len(V)
    budget = _square(transfer_rays) ** 2 * n  # the uniform estimate's rays
    first_rays = transfer_rays * (1.0 - adaptive) if adaptive > 0 else transfer_rays
    local = stratified_cosine(first_rays, rng)  # (R, 3): rounded to a square
    R = len(local)
    if adaptive > 0 and R < 4:
        raise ValueError(f"adaptive transfer with {transfer_rays} rays a vertex: the first pass has {R}, too few to "
                         "measure the noise (four at least); give more rays or no adaptive share")
    G = GROUPS if R >= 4 else 1
    if offset is None:
        offset = tolerance.transfer_offset(rays.extent if hasattr(rays, "extent") else float(np.ptp(V, axis=0).max()))
    from scipy import sparse

    # a random turn about the normal per vertex decorrelates neighbours' strata, a key per vertex
    # orders its strata's groups (both drawn in block order)
    angles = rng.random(n) * 2 * math.pi
    keys = rng.integers(0, 2 ** 63, n, dtype=np.uint64)
    context = {"V": V, "N": N, "F": F, "rho": rho, "offset": float(offset), "order": order}
    if map_blocks is None:
        context["face_n"], context["frames"] = _face_normals(V, F), tangent_frames(N)

    def run(jobs):
        if map_blocks is None:
            return [transfer_block(context, rays, *job) for job in jobs]
        return map_blocks(context, jobs)

    def gather(results, groups):
        K = sh.n_coefficients(order)
        T0g = np.concatenate([r[0] for r in results]) if results else np.zeros((0, groups, K))
        Mg = sparse.vstack([r[1] for r in results], format="csr") if results else sparse.csr_matrix((0, n))
        share = np.concatenate([r[2] for r in results]) if results else np.zeros((0, groups))
        return T0g, Mg, share, sum(r[3] for r in results), sum(r[4] for r in results)

    def converge(T0, bounce):
        total, prev, changes = T0.copy(), T0, []
        ref = float(np.abs(T0).sum()) or 1.0
        for _ in range(bounces):
            prev = bounce(prev)
            total += prev
            changes.append(round(float(np.abs(prev).sum()) / ref, 6))
        return total, changes

    jobs = [(slice(s, min(s + block, n)), angles[s:min(s + block, n)], local, keys[s:min(s + block, n)])
            for s in range(0, n, block)]
    T0g, Mg, share, n_sky, n_back = gather(run(jobs), G)
    T0 = T0g.sum(axis=1)
    first = time.perf_counter() - t0
    # the bounces through the rows by group (summed as they go): one matrix in memory, not two
    total, changes = converge(T0, lambda x, rows=Mg: (rows @ x).reshape(n, G, x.shape[-1]).sum(axis=1))
    weights = uniform_sky(order) if sky is None else np.asarray(sky, np.float64)
    noise = transfer_noise(T0g, Mg, total, weights, share)
    M = _sum_groups(Mg, G)
    del Mg
    n_all = n * R
    refined = None
    if adaptive > 0 and n:
        # the rays held back, three times a vertex's first-pass rays each, where the noise is largest
        local2 = stratified_cosine(3 * R, rng)
        R2 = len(local2)
        k = min(n, max(0, (budget - n * R) // R2))
        # chosen by the variance averaged over each vertex's neighbours (one vertex's estimate has
        # three degrees of freedom; its neighbours' noise is much the same, their rays its own)
        order_ = np.argsort(-_ring_mean(noise ** 2, F, n), kind="stable")
        pick = np.sort(order_[:k])
        angles2 = rng.random(k) * 2 * math.pi
        keys2 = rng.integers(0, 2 ** 63, k, dtype=np.uint64)
        first_noise = noise.copy()
        if k:
            jobs2 = [(pick[s:s + block], angles2[s:s + block], local2, keys2[s:s + block]) for s in range(0, k, block)]
            T0g2, Mg2, share2, sky2, back2 = gather(run(jobs2), GROUPS)
            # the vertex's estimate: both passes, each weighted by its rays
            a, b = R / (R + R2), R2 / (R + R2)
            T0[pick] = a * T0[pick] + b * T0g2.sum(axis=1)
            keep = np.ones(n, bool)
            keep[pick] = False
            D = sparse.diags(np.where(keep, 1.0, a))
            E = sparse.csr_matrix((np.full(k, b), (pick, np.arange(k))), shape=(n, k))
            M = (D @ M + E @ _sum_groups(Mg2.copy(), GROUPS)).tocsr()  # Mg2 measures the noise below
            total, changes = converge(T0, lambda x: M @ x)
            # the first pass's noise at the chosen vertices (measured with its own transfer at the
            # hits) and the second's, combined as their estimates are
            noise[pick] = np.sqrt((a * noise[pick]) ** 2 + (b * transfer_noise(T0g2, Mg2, total, weights, share2)) ** 2)
            del Mg2
            n_sky += sky2
            n_back += back2
            n_all += k * R2
        mean_e = float(np.mean(total @ weights)) or 1.0
        refined = {"share_held_back_asked": float(adaptive),
                   "share_held_back": round((budget - n * R) / budget, 6) if budget else 0.0,
                   "rays_left_unused": int(budget - n_all), "vertices_refined": int(k),
                   "rays_at_refined": int(R + R2), "first_pass_rays_per_vertex": int(R),
                   "noise_before_relative_rms": round(float(np.sqrt(np.mean(first_noise ** 2))) / mean_e, 6)}
    seconds = time.perf_counter() - t0
    report = {"transfer_rays_per_vertex": int(R) if refined is None or not n else round(n_all / n, 3),
              "transfer_rays": int(n_all), "bounces": int(bounces),
              "bounce_change": changes, "sky_fraction": round(n_sky / n_all, 6) if n_all else 0.0,
              "back_face_fraction": round(n_back / n_all, 6) if n_all else 0.0, "bounce_matrix_nonzeros": int(M.nnz),
              "transfer_first_pass_seconds": round(first, 3), "transfer_seconds": round(seconds, 3), "sh_order": order,
              "noise": noise_summary(noise, total @ weights, "a uniform sky of radiance 1" if sky is None
                                     else "the day's mean sky (luminance)", refined),
              "noise_per_vertex": noise.astype(np.float32)}
    if keep_matrix:
        return total.astype(np.float32), report, M
    return total.astype(np.float32), report


def _ring_mean(x, F, n):
    """(n,) the mean of ``x`` over the vertices each vertex shares a face with (each counted once
    a face; the vertex itself left out: its own value chose nothing of its neighbours'); its own
    value where it has none."""
    from scipy import sparse

    from meshprep.core.certified import vertex_faces

    off, around = vertex_faces(F, n)
    A = sparse.csr_matrix((np.ones(len(around)), around, off), shape=(n, len(F)))  # vertex-face incidence
    P = (A @ A.T).tocsr()  # vertex-vertex, weighted by the faces they share
    P = (P - sparse.diags(P.diagonal())).tocsr()
    count = np.asarray(P.sum(axis=1)).ravel()
    return np.where(count > 0, (P @ x) / np.maximum(count, 1), x)


def noise_summary(noise, irradiance, sky, refined=None):
    """The report's figures of the per-vertex noise ``noise`` (the standard deviation of each
    vertex's sky irradiance) against the mean of ``irradiance`` over the vertices — the measure
    the pictures' relative RMSE uses."""
    mean_e = float(np.mean(irradiance)) if len(irradiance) else 0.0
    out = {"estimator": "the spread of four stratum groups' estimates per vertex (an upper estimate)",
           "sky": sky, "mean_sky_irradiance": round(mean_e, 6)}
    if len(noise) and mean_e > 0 and np.isfinite(noise).all():
        rel = noise / mean_e
        out.update({"relative_rms": round(float(np.sqrt(np.mean(rel ** 2))), 6),
                    "relative_median": round(float(np.median(rel)), 6),
                    "relative_p95": round(float(np.percentile(rel, 95)), 6),
                    "relative_max": round(float(rel.max()), 6)})
    if refined is not None:
        out["adaptive"] = refined
    return out
