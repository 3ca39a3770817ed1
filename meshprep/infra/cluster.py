"""Past one machine: a dask.distributed cluster as an executor of the stages' tasks, with the
same answer as on one core.

``--scheduler local[:N]`` starts a LocalCluster of N worker processes (one thread each) on this
machine; ``--scheduler ADDRESS`` (``tcp://host:8786``) joins a running scheduler; ``meshprep
run`` keeps one cluster for all its stages (:func:`session`). This module connects, scatters,
submits and gathers (:class:`Cluster`, the interface :mod:`meshprep.infra.executors` states);
what each stage sends and receives is the stage's own (``meshprep/<stage>/tasks.py``: sky's
probes, lod's tiles and bands, cull's ray batches, bake's shadow and transfer rays). Data
moves by scatter and task arguments, never by shared files: what a stage's tasks all need goes
to every worker once (broadcast), and a worker builds what it derives from it (an Embree scene)
once per scattered object, not per task (:func:`meshprep.infra.executors.kept`). Every worker
builds from the client's arrays, so its rays and their answers are those of the single process,
bit for bit.

A killed worker's tasks run again elsewhere (Dask's own recovery); a task's answer depends on
its arguments only, so the result is unchanged. Each stage's report gives workers, tasks, bytes
scattered / sent / received, seconds per task (median, max), the seconds outside tasks and the
workers' largest peak memory.
"""

import contextlib

from meshprep.infra.errors import InputError
from meshprep.infra.executors import forget, peak_rss_mb


class Cluster:
    """A dask.distributed client for ``spec`` ("local", "local:N" or a scheduler address);
    a context manager that closes what it started. Raises :class:`InputError` naming the
    address where the scheduler cannot be reached."""

    def __init__(self, spec, timeout=10.0, worker_timeout=60.0):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
        self.spec = str(spec)
        self._futures = None
        self.local = None
        if self.spec == "local" or self.spec.startswith("local:"):
            n = self.spec.partition(":")[2] or "2"
            if not n.isdigit() or int(n) < 1:
                raise InputError(f"--scheduler {spec}: give local or local:N with N >= 1 worker processes")
            import logging

            logging.getLogger("distributed").setLevel(logging.ERROR)
            self.local = LocalCluster(n_workers=int(n), threads_per_worker=1, processes=True, dashboard_address=None)
            try:
                self.client = Client(self.local)
            except Exception:
                self.local.close()
                raise
        else:
            try:
                self.client = Client(self.spec, timeout=timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--scheduler {spec}: cannot reach the scheduler ({exc.__class__.__name__}: "
                                 f"{str(exc).splitlines()[0] if str(exc) else 'no answer'})") from None
            try:  # a scheduler without workers would take the tasks and never run them
                self.client.wait_for_workers(1, timeout=worker_timeout)
            except (TimeoutError, OSError):
                self.client.close()
                raise InputError(f"--scheduler {spec}: the scheduler has no workers (none joined within "
                                 f"{worker_timeout:.0f} s); start some with `dask worker {spec}`") from None

    @property
    def workers(self):
        return len(self.client.scheduler_info()["workers"])

    def scatter(self, obj):
        """``obj`` on every worker (broadcast); a future whose ``key`` names it."""
        [future] = self.client.scatter([obj], broadcast=True)
        return future

    def submit(self, fn, *args):
        """``fn(*args)`` as a task (not pure: every call runs); tasks that carry their data on
        purpose, so that the scheduler can run them again where a worker is lost."""
        with _large_tasks():
            return self.client.submit(fn, *args, pure=False)

    def gather(self, futures, progress=None):
        """The futures' results in their order, ``progress()`` after each one that completes."""
        from distributed import as_completed

        where = {f.key: k for k, f in enumerate(futures)}
        results = [None] * len(futures)
        for fut in as_completed(futures):
            results[where[fut.key]] = fut.result()
            if progress is not None:
                progress()
        return results

    def map(self, fn, items):
        """``fn(item)`` as a task each: the results in the items' order (the executors'
        interface, :mod:`meshprep.infra.executors`)."""
        return self.gather([self.submit(fn, x) for x in items])

    def futures(self):
        """A :class:`concurrent.futures.Executor` face of the client (one, made when first asked)."""
        if self._futures is None:
            self._futures = _QuietExecutor(self.client.get_executor(pure=False))
        return self._futures

    def peak_memory_mb(self):
        """The workers' largest peak resident memory so far [MB], or None where they do not say."""
        try:
            peaks = list(self.client.run(peak_rss_mb, on_error="ignore").values())
        except Exception:  # a figure for the report only: never fail the stage over it
            peaks = []
        peaks = [p for p in peaks if isinstance(p, (int, float))]
        return max(peaks) if peaks else None

    def close(self):
        """Close the client (and a LocalCluster it started); a remote worker drops the scenes it
        keeps for meshprep (a full-resolution scene each) first."""
        try:
            if self.local is None:
                self.client.run(forget, on_error="ignore")
        finally:
            self.client.close()
            if self.local is not None:
                self.local.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


#: clusters held open for several stages (:func:`session`): spec -> Cluster or None (not started yet)
_sessions = {}


@contextlib.contextmanager
def session(spec):
    """Keep one cluster for ``spec`` while the block runs (``meshprep run``): every stage that
    :func:`connect` asks for it gets the same one, started at the first stage that needs it (a
    cached run starts none) and closed at the end. ``spec`` None: nothing."""
    if not spec or spec in _sessions:
        yield
        return
    _sessions[spec] = None
    try:
        yield
    finally:
        c = _sessions.pop(spec, None)
        if c is not None:
            c.close()


@contextlib.contextmanager
def connect(spec):
    """The cluster for ``spec``: the :func:`session`'s where one holds it, else one of its own,
    closed after the block."""
    if spec in _sessions:
        if _sessions[spec] is None:
            _sessions[spec] = Cluster(spec)
        yield _sessions[spec]
        return
    with Cluster(spec) as c:
        yield c


@contextlib.contextmanager
def _large_tasks():
    """Tasks that carry their data on purpose: Dask's advice against large graphs kept off the
    user's terminal."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sending large graph", category=UserWarning)
        yield


class _QuietExecutor:
    """The client's ``concurrent.futures`` face, its submissions under :func:`_large_tasks`."""

    def __init__(self, executor):
        self.executor = executor

    def submit(self, fn, *args):
        with _large_tasks():
            return self.executor.submit(fn, *args)
