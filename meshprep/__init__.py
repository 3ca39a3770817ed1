"""meshprep: prepare huge scanned models and a day of HDR skies for real-time, pre-lit display.

The packages are the pipeline in order — :mod:`meshprep.split`, :mod:`meshprep.lod`,
:mod:`meshprep.cull`, :mod:`meshprep.buffers`, :mod:`meshprep.sky`, :mod:`meshprep.bake`,
:mod:`meshprep.runtime` — with :mod:`meshprep.synthetic` (the synthetic scene) beside them;
under them :mod:`meshprep.formats` (every reader and writer), :mod:`meshprep.core` (mesh,
geometry, rays, tolerances) and :mod:`meshprep.infra` (errors, atomic writes, limits,
progress, executors); over them :mod:`meshprep.pipelines` (the stage registry, each stage's
command, ``run``) and :mod:`meshprep.cli`, the command line.
"""

__version__ = "0.1.0"
