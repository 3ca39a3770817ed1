"""Face adjacency for cull: the face across each edge (the sampler's silhouette test) and
vertex-adjacent rings (the safety margin kept around the faces found)."""

import numpy as np


def face_neighbours(faces_welded):
    """(n_faces, 3) int64: the face across edge k (corners k, k+1) of each face, -1 on a
    boundary. Where more than two faces share an edge, each is paired with the next one
    around the sorted list (every non-manifold fan stays connected)."""
    n = len(faces_welded)
    a = faces_welded.reshape(-1)
    b = faces_welded[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo.astype(np.int64) * (int(faces_welded.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    nb = np.full(3 * n, -1, np.int64)
    same = np.flatnonzero(ks[1:] == ks[:-1])
    # pair each half-edge with its successor in the run, and the last with the first
    first = np.ones(len(ks), bool)
    first[1:] = ks[1:] != ks[:-1]
    run_start = np.maximum.accumulate(np.where(first, np.arange(len(ks)), 0))
    nb[order[same]] = order[same + 1] // 3
    last = np.ones(len(ks), bool)
    last[:-1] = ks[1:] != ks[:-1]
    wrap = last & ~first  # runs of two or more: the last half-edge points back at the first
    nb[order[wrap]] = order[run_start[wrap]] // 3
    return nb.reshape(n, 3)


def ring(faces_welded, seed_mask, k, allowed=None):
    """Faces within ``k`` vertex-adjacent steps of ``seed_mask`` (a superset of it),
    restricted to ``allowed`` when given."""
    mask = seed_mask.copy()
    if k <= 0:
        return mask
    n_v = int(faces_welded.max()) + 1
    for _ in range(k):
        touched = np.zeros(n_v, bool)
        touched[faces_welded[mask].reshape(-1)] = True
        grown = touched[faces_welded].any(axis=1)
        if allowed is not None:
            grown &= allowed
        if (grown == mask).all():
            break
        mask = grown | mask
    return mask
