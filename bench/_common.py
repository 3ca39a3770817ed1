"""What the benchmarks share: the scene they run on."""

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
