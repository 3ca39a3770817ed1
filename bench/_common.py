"""What the benchmarks share: the scene they run on, and pymeshlab's Hausdorff distance (the peer measure)."""

import tempfile
from pathlib import Path


def scene_folder(path, scale):
    """``path`` (a synthetic scene folder) or, when None, a fresh ``scale`` scene (seed 0)."""
    if path is not None:
        return Path(path)
    from meshprep.pipelines.command import synth

    folder = Path(tempfile.mkdtemp()) / scale
    synth(folder, scale, 0)
    return folder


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
