"""Where a stage's work runs: one interface, four executors — :class:`InProcess` (one after
the other, here), :class:`Threads` (a pool of threads: work that releases the interpreter's
lock, as Embree's ray casts do), :class:`Processes` (spawned worker processes: Python work
that holds it, as lod's measure does) and the Dask cluster of :mod:`meshprep.infra.cluster`.
Each has ``workers`` (how many tasks run at once), ``submit(fn, *args)`` (a
:class:`concurrent.futures.Future`-like object with ``result()``), ``map(fn, items)`` (the
results in the items' order) and ``close()``. ``-j/--threads N`` is N workers, whichever runs
them (:func:`local`).

What a stage's tasks need from wherever they run: what a worker keeps between tasks
(:func:`kept`, :func:`forget`) and the figures a stage reports about the tasks it sent
(:func:`task_report`). A stage's task functions for a cluster live beside its algorithm
(``meshprep/<stage>/tasks.py``) and take the cluster through these methods only, so that no
algorithm imports the scheduler:

- ``scatter(obj)``: ``obj`` sent to every worker once; the handle goes in tasks' arguments
  (a task receives ``obj``), has a ``key`` and is let go with ``release()``;
- ``submit(fn, *args)``: a task; a future with ``result()``;
- ``gather(futures, progress=None)``: the futures' results in their order;
- ``futures()``: a :class:`concurrent.futures.Executor` face, for schedulers that wait with
  :func:`concurrent.futures.wait`;
- ``workers``, ``spec`` and ``peak_memory_mb()`` for the report.
"""

import os
import threading
import time
from concurrent.futures import Future

import numpy as np


class InProcess:
    """Every task here, at once, one after the other: ``submit`` returns a future already done
    (its exception set where the task raised)."""

    workers = 1

    def submit(self, fn, *args):
        future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:  # the caller's future.result() raises it, as a pool's does
            future.set_exception(exc)
        return future

    def map(self, fn, items):
        return [fn(x) for x in items]

    def imap(self, fn, items):
        """The results in the items' order, each as soon as it (and those before it) is done."""
        return (fn(x) for x in items)

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Threads(InProcess):
    """``n`` worker threads (one: here, as :class:`InProcess`)."""

    def __init__(self, n):
        from concurrent.futures import ThreadPoolExecutor

        self.workers = max(int(n), 1)
        self.pool = ThreadPoolExecutor(self.workers) if self.workers > 1 else None

    def submit(self, fn, *args):
        return super().submit(fn, *args) if self.pool is None else self.pool.submit(fn, *args)

    def map(self, fn, items):
        items = list(items)
        if self.pool is None or len(items) < 2:
            return [fn(x) for x in items]
        return list(self.pool.map(fn, items))

    def imap(self, fn, items):
        """As :meth:`InProcess.imap`; every item on the pool, even a single one."""
        return super().imap(fn, items) if self.pool is None else self.pool.map(fn, items)

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None


#: how often a worker process looks whether its parent is still there [s]
PARENT_CHECK_S = 0.5


def _watch_parent(parent):
    """Exit this worker process as soon as the process that started it (pid ``parent``) is
    gone: a parent killed with SIGKILL cannot stop its pool, whose workers would otherwise wait
    on its queue forever (each holding its share of a scene). Polls ``getppid``: a child whose
    parent dies is handed to another (init or a subreaper), on every POSIX system."""
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent:
            os._exit(3)


def _worker_start(parent, initializer):
    threading.Thread(target=_watch_parent, args=(parent,), name="meshprep-parent-watch", daemon=True).start()
    if initializer is not None:
        initializer()


class Processes(InProcess):
    """``n`` spawned worker processes (a fresh interpreter each: nothing inherited but what
    ``initializer`` sets); tasks and their results travel pickled. Each worker exits within
    :data:`PARENT_CHECK_S` of its parent's death, however the parent died
    (:func:`_watch_parent`)."""

    def __init__(self, n, initializer=None):
        import functools
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers = max(int(n), 1)
        self.pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=functools.partial(_worker_start, os.getpid(), initializer))

    def submit(self, fn, *args):
        return self.pool.submit(fn, *args)

    def map(self, fn, items):
        return list(self.imap(fn, items))

    def imap(self, fn, items):
        return (f.result() for f in [self.pool.submit(fn, x) for x in items])

    def close(self):
        self.pool.shutdown(cancel_futures=True)


def local(threads, kind="threads", initializer=None):
    """The executor of ``threads`` workers on this machine: :class:`InProcess` for one,
    else :class:`Threads` or (``kind`` "processes") :class:`Processes`."""
    n = max(int(threads or 1), 1)
    if n == 1:
        return InProcess()
    if kind == "processes":
        return Processes(n, initializer)
    if kind != "threads":
        raise ValueError(f"unknown executor kind {kind!r}: threads or processes")
    return Threads(n)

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
