"""What a stage's tasks need from wherever they run, whatever runs them: what a worker keeps
between tasks (:func:`kept`, :func:`forget`) and the figures a stage reports about the tasks it
sent (:func:`task_report`).

A stage's task functions live beside its algorithm (``meshprep/<stage>/tasks.py``) and take an
executor — today the Dask cluster of :mod:`meshprep.infra.cluster` — through these methods
only, so that no algorithm imports the scheduler:

- ``scatter(obj)``: ``obj`` sent to every worker once; the handle goes in tasks' arguments
  (a task receives ``obj``), has a ``key`` and is let go with ``release()``;
- ``submit(fn, *args)``: a task; a future with ``result()``;
- ``gather(futures, progress=None)``: the futures' results in their order;
- ``futures()``: a :class:`concurrent.futures.Executor` face, for schedulers that wait with
  :func:`concurrent.futures.wait`;
- ``workers``, ``spec`` and ``peak_memory_mb()`` for the report.
"""

import threading

import numpy as np

#: what tasks keep on this process: name -> {scattered key: what was built}
_KEPT = {}
_KEPT_LOCK = threading.Lock()


def kept(name, key, build):
    """What ``build()`` makes, kept in this worker process under ``name`` for the scattered
    data ``key`` — one at a time: a worker holds one full-resolution scene."""
    with _KEPT_LOCK:
        cache = _KEPT.setdefault(name, {})
        if key not in cache:
            cache.clear()
            cache[key] = build()
        return cache[key]


def forget():
    """Drop what tasks keep in this process (a worker's scenes, before its client closes)."""
    with _KEPT_LOCK:
        _KEPT.clear()


def peak_rss_mb():
    """This process's peak resident memory [MB] so far."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(peak / (2**20 if sys.platform == "darwin" else 2**10), 1)


def task_report(executor, tasks, scattered, sent, received, task_seconds, wall):
    """The executor's figures for a report: workers, tasks, bytes, seconds per task and outside,
    and the workers' largest peak resident memory so far."""
    return {"scheduler": executor.spec, "workers": executor.workers, "tasks": int(tasks),
            "worker_peak_memory_mb": executor.peak_memory_mb(),
            "bytes_scattered": int(scattered), "bytes_sent": int(sent), "bytes_received": int(received),
            "task_seconds_median": round(float(np.median(task_seconds)), 4) if len(task_seconds) else 0.0,
            "task_seconds_max": round(float(np.max(task_seconds)), 4) if len(task_seconds) else 0.0,
            "seconds_outside_tasks": round(max(wall - sum(task_seconds) / max(executor.workers, 1), 0.0), 3)}
