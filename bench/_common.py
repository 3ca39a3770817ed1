"""What the benchmarks share: the scene they run on, pymeshlab's Hausdorff distance (the peer
measure) and a dense exact one (libigl)."""

import tempfile
from pathlib import Path

import numpy as np


def scene_folder(path, scale):
    """``path`` (a synthetic scene folder) or, when None, a fresh ``scale`` scene (seed 0)."""
    if path is not None:
        return Path(path)
    from meshprep.pipelines.command import synth

    folder = Path(tempfile.mkdtemp()) / scale
    synth(folder, scale, 0)
    return folder


def dense_distance(a, b, steps=12):
    """The largest distance [m] from ``a`` to ``b`` (meshes) at every vertex of ``a`` and on a
    barycentric grid of ``steps`` steps an edge over every face of it (91 points a face at 12),
    each an exact point-to-mesh distance (libigl's AABB tree): another library and another
    sampling than lod's measure, dense where pymeshlab samples at random."""
    import igl

    c = a.vertices.mean(axis=0)
    Vb = np.ascontiguousarray(b.vertices - c, np.float64)
    Fb = np.ascontiguousarray(b.faces, np.int64)
    tree = igl.AABB()
    tree.init(Vb, Fb)
    i, j = np.meshgrid(np.arange(steps + 1), np.arange(steps + 1), indexing="ij")
    keep = i + j <= steps
    u, v = i[keep] / steps, j[keep] / steps
    worst = 0.0
    for at in range(0, a.n_faces, 20_000):  # a block of faces at a time
        T = a.vertices[a.faces[at:at + 20_000]] - c
        P = T[:, None, 0] + u[None, :, None] * (T[:, None, 1] - T[:, None, 0]) + \
            v[None, :, None] * (T[:, None, 2] - T[:, None, 0])
        d2, _, _ = tree.squared_distance(Vb, Fb, np.ascontiguousarray(P.reshape(-1, 3)))
        worst = max(worst, float(np.sqrt(np.max(d2))))
    return worst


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
