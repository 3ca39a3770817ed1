"""Per-vertex normals."""

import numpy as np


def vertex_normals(vertices, faces):
    """(n_verts, 3) float64 [unit]: area-weighted average of adjacent face normals.

    Vertices used by no face (or only degenerate ones) get (0, 0, 1).
    """
    return normalise(vertex_normal_sums(vertices, faces))


def vertex_normal_sums(vertices, faces):
    """(n_verts, 3) float64: the sum of each vertex's adjacent faces' normals, each twice the
    face's area long (the sums of two pieces of a mesh add up to the whole mesh's)."""
    V, F = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # (n_faces, 3), |fn| = 2 area
    N = np.zeros_like(V)
    for a in range(3):
        for k in range(3):
            N[:, a] += np.bincount(F[:, k], fn[:, a], minlength=len(V))
    return N


def normalise(N):
    """Rows of ``N`` (n, 3) made unit length; zero rows become (0, 0, 1)."""
    N = np.array(N, np.float64, copy=True)
    length = np.linalg.norm(N, axis=1)
    ok = length > 0
    N[ok] /= length[ok, None]
    N[~ok] = (0.0, 0.0, 1.0)
    return N
