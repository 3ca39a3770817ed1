"""Bounced sunlight: the sunlight that reaches a vertex after one or more diffuse bounces,
per shadow step, stored as four basis functions of the day per vertex.

The seed's equation lights a vertex by the sun only directly (its shadow bit) and by the
sky with interreflections (the SH transfer); sunlit marble lighting the shaded side of a
column is missing — 12-18 % of the path-traced picture. The transfer pass already keeps,
for every ray of every vertex, where it lands (a sparse matrix M of barycentric weights times
the hit's albedo luminance over the ray count, :mod:`meshprep.bake.transfer`). Per unit
sun irradiance, the direct light of step t at vertex v is ``D[v, t] = b_t · max(0, n·l_t)``
(the soft sun's share in place of b_t where there is one); after k bounces it is ``M^k D``,
and the bounced light is ``G = Σ_{k=1..bounces} M^k D`` — the same bounces and the same
rays as the sky's interreflections.

G has a row per vertex and a column per step (92 floats a vertex: too many for a vertex
attribute). It changes smoothly through the day, so it is fitted by its best rank-4
approximation (truncated SVD: the least-squares optimum, Eckart-Young): ``G ≈ U W`` with U
(n, 4) per vertex — one VEC4 attribute, ``_SUNBOUNCE`` — and W (4, steps) per step, written
into each lapse entry as ``sun_bounce_weights`` (between steps, interpolated). The shaders
add ``(U · w_t) E_sun`` to the irradiance. The fit's error against the per-step G it
approximates is in the report.
"""

import time

import numpy as np

RANK = 4


def direct_light(normals, sun_dirs, state):
    """(n, steps) float64: the direct sunlight per unit irradiance, ``state · max(0, n·l)``;
    ``state`` (n, steps) the shadow bits or the soft sun's shares; steps with the sun down
    give 0."""
    L = np.asarray(sun_dirs, np.float64)
    cos = np.clip(np.asarray(normals, np.float64) @ L.T, 0.0, None)
    cos[:, L[:, 2] <= 0] = 0.0
    return np.asarray(state, np.float64) * cos


def bounced(M, direct, bounces):
    """(n, steps) float64: ``Σ_{k=1..bounces} M^k direct``."""
    G = np.zeros_like(direct)
    prev = direct
    for _ in range(int(bounces)):
        prev = M @ prev
        G += prev
    return G


def fit(G, rank=RANK):
    """The rank-``rank`` least-squares fit of G (n, steps): U (n, rank) float32 and W (rank,
    steps) float64 with ``U W ≈ G``, from the eigenvectors of the steps' Gram matrix (steps
    is small); and the fit's figures (its error measured with U rounded to float32)."""
    G = np.asarray(G, np.float64)
    n, steps = G.shape
    r = min(rank, steps)
    C = G.T @ G
    vals, vecs = np.linalg.eigh(C)
    order = np.argsort(vals)[::-1][:r]
    V = vecs[:, order]  # (steps, r), orthonormal
    U = (G @ V).astype(np.float32)
    W = V.T.copy()
    if r < rank:
        U = np.hstack([U, np.zeros((n, rank - r), np.float32)])
        W = np.vstack([W, np.zeros((rank - r, steps))])
    approx = U.astype(np.float64) @ W
    norm = float(np.linalg.norm(G))
    per_step = np.linalg.norm(G - approx, axis=0) / np.maximum(np.linalg.norm(G, axis=0), 1e-300)
    lit = np.linalg.norm(G, axis=0) > 0
    error = round(float(np.linalg.norm(G - approx)) / norm, 6) if norm else 0.0
    return U, W, {"rank": int(rank), "relative_error": error,
                  "relative_error_worst_step": round(float(per_step[lit].max()), 6) if lit.any() else 0.0,
                  "singular_values_share": [round(float(np.sqrt(max(v, 0.0)) / np.sqrt(max(vals.max(), 1e-300))), 6)
                                            for v in vals[order]]}


def sun_bounce(M, normals, sun_dirs, state, bounces, rank=RANK):
    """U (n, rank) float32, W (rank, steps) and a report: the bounced sunlight of every step
    (:func:`bounced`) and its fit (:func:`fit`)."""
    t0 = time.perf_counter()
    D = direct_light(normals, sun_dirs, state)
    G = bounced(M, D, bounces)
    U, W, figures = fit(G, rank)
    mean_direct = float(D.mean())
    residual = float(np.linalg.norm(G - U.astype(np.float64) @ W))
    return U, W, {"attribute": "_SUNBOUNCE", "bounces": int(bounces), **figures,
                  "fit_error_to_direct": round(residual / float(np.linalg.norm(D)), 6) if mean_direct else 0.0,
                  "bounced_to_direct": round(float(G.mean()) / mean_direct, 6) if mean_direct else 0.0,
                  "seconds": round(time.perf_counter() - t0, 3)}


def entry_weights(W, lapse):
    """Per lapse entry, the step weights at its step position (entry index / sky_per_step),
    interpolated linearly between steps: a list of (rank,) lists."""
    per = int(lapse["sky_per_step"])
    steps = W.shape[1]
    out = []
    for k in range(len(lapse["entries"])):
        s = min(k / per, steps - 1.0)
        t = min(int(s), steps - 1)
        u = s - t
        w = W[:, t] if u == 0 or t + 1 >= steps else (1 - u) * W[:, t] + u * W[:, t + 1]
        out.append([float(f"{x:.7g}") for x in w])
    return out
