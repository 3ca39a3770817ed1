"""lod's tiles (and its second pass over their seams) as tasks on an executor (a Dask cluster,
:mod:`meshprep.infra.cluster`). Enforced (the default): a task a tile, then a task a piece of the
second pass over the tile seams, every band's at the same time — its vertices, faces and
attributes in (a seam piece's input and output around it too), its faces and figures out, its
enforcement and measure run on the worker; the client joins the tiles and checks where seam
pieces meet. Measured but not enforced, with several bands: a task a band. Otherwise a task a
tile (and a seam piece): its faces, positions, attributes and locks in, the simplified faces out.
"""

import os
import time

import numpy as np

from meshprep.infra.executors import task_report
from meshprep.lod.bands import _band_process, enforce_piece, simplify_piece


def _piece_task(*args):
    t = time.perf_counter()
    faces = simplify_piece(*args)
    return faces.astype(np.int32), time.perf_counter() - t


def _enforce_task(*args):
    """A tile (or a seam piece) of an enforced band, its measure included
    (:func:`meshprep.lod.bands.enforce_piece`)."""
    t = time.perf_counter()
    G, figures = enforce_piece(*args)
    return G.astype(np.int32), figures, time.perf_counter() - t


def _band_task(args, measure, max_faces):
    """A whole measured band on a worker (not enforced): its simplification and its measure
    (:func:`meshprep.lod.bands.simplify_band`, its tiles on the machine's cores)."""
    t = time.perf_counter()
    G, entry = _band_process(*args, measure, max_faces, os.cpu_count() or 1)
    return G.astype(np.int32), entry, time.perf_counter() - t


class _BandResult:
    """A band task's result as :func:`meshprep.lod.bands.simplify_bands` waits for it."""

    def __init__(self, tasks, future):
        self.tasks, self.future = tasks, future

    def result(self):
        t = time.perf_counter()
        G, entry, seconds = self.future.result()
        self.tasks.wall += time.perf_counter() - t
        self.tasks.task_seconds.append(seconds)
        self.tasks.received += G.nbytes
        if self.tasks.progress is not None:
            self.tasks.progress()
        return G.astype(np.int64), entry


class PieceTasks:
    """lod's tiles (and its second pass over their seams) as tasks on ``cluster``. Enforced
    tiles go as :meth:`submit_tile` (a task a tile, its enforcement, measure and proof on the
    worker; then a task a seam piece; every band's at the same time); measured bands as :meth:`submit_band` (a task a band);
    otherwise a task a tile: called with a list of :func:`meshprep.lod.bands.simplify_piece`
    argument tuples (a tile's faces in its own vertex indices, its vertices' float32 positions,
    attributes and locks, the weights and the error), the simplified faces out (meshoptimizer
    is deterministic: the faces a thread would give). Figures summed for the report."""

    def __init__(self, cluster, progress=None):
        self.cluster = cluster
        self.progress = progress  # called as each task is done
        self.task_seconds = []
        self.sent = 0
        self.received = 0
        self.wall = 0.0

    def __call__(self, pieces):
        t0 = time.perf_counter()
        futures = [self.cluster.submit(_piece_task, *a) for a in pieces]
        self.sent += sum(x.nbytes for a in pieces for x in a if isinstance(x, np.ndarray))
        out = []
        for faces, seconds in self.cluster.gather(futures, self.progress):
            out.append(faces.astype(np.int64))
            self.task_seconds.append(seconds)
            self.received += faces.nbytes
        self.wall += time.perf_counter() - t0
        return out

    @property
    def slots(self):
        """Enforced tiles waiting at most (:func:`meshprep.lod.bands._tiles_at_once`): two a worker."""
        return 2 * max(self.cluster.workers, 1)

    def submit_tile(self, job):
        """An enforced tile (or seam piece) as a task, its measure and proof on the worker:
        :func:`meshprep.lod.bands.enforce_piece` arguments in; a ``concurrent.futures`` future out."""
        t0 = time.perf_counter()
        fut = self.cluster.futures().submit(_enforce_task, *job)
        self.sent += sum(x.nbytes for x in job if isinstance(x, np.ndarray))
        self.wall += time.perf_counter() - t0
        return fut

    def tile_result(self, future):
        """A done :meth:`submit_tile` future's (faces, figures)."""
        G, figures, seconds = future.result()
        self.task_seconds.append(seconds)
        self.received += G.nbytes
        if self.progress is not None:
            self.progress()
        return G.astype(np.int64), figures

    def submit_band(self, args, measure, max_faces):
        """A measured band as one task (its measure then runs on the worker, not here): its
        vertices, faces, attributes, weights and error in, its faces and report figures out."""
        t0 = time.perf_counter()
        fut = self.cluster.submit(_band_task, args, measure, max_faces)
        self.sent += sum(x.nbytes for x in args if isinstance(x, np.ndarray))
        self.wall += time.perf_counter() - t0
        return _BandResult(self, fut)

    def report(self):
        return task_report(self.cluster, len(self.task_seconds), 0, self.sent, self.received, self.task_seconds,
                            self.wall)
