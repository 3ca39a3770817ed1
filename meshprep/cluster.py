"""Past one machine: the heavy loops as dask.distributed tasks, with the same answer as on one
core.

``--scheduler local[:N]`` starts a LocalCluster of N worker processes (one thread each) on this
machine; ``--scheduler ADDRESS`` (``tcp://host:8786``) joins a running scheduler; ``meshprep
run`` keeps one cluster for all its stages (:func:`session`). Data moves by scatter and task
arguments, never by shared files: what a stage's tasks all need goes to every worker once
(broadcast), and a worker builds what it derives from it (an Embree scene) once per scattered
object, not per task (:func:`_kept`). Every worker builds from the client's arrays, so its rays
and their answers are those of the single process, bit for bit. What each stage sends:

- **sky** (:func:`probe_encodings`): a task a probe — the file's bytes in (a worker writes them
  to a temporary file of its own and reads it as the client would), its SH and sun out;
- **lod** (:class:`PieceTasks`): enforced (the default), a task a tile, then a task a piece of
  the second pass over the tile seams, every band's at the same time — its vertices, faces and attributes in (a seam piece's
  input and output around it too), its faces and figures out, its enforcement and measure run
  on the worker; the client joins the tiles and checks where seam pieces meet. Measured but
  not enforced, with several bands: a task a band. Otherwise a task a tile (and a seam piece):
  its faces, positions, attributes and locks in, the simplified faces out;
- **cull** (:class:`SamplerTasks`): the model and occluders, neighbours, room and windows
  scattered once; a task is one batch of a phase (its kind and a few numbers; for an adaptive
  phase its faces and their finders' eyes, and once a phase the visible faces packed 8 to a
  byte), its rays cast with every face's met-before bit cleared, so what it lists depends on the
  task alone; out: the faces it found with their eyes and its front-hit counts per face. The
  client merges the results in task order, as the threads' are merged: the same kept faces;
- **bake's shadow rays** (:func:`shadow_bits`): the full-resolution occluders scattered once; a
  block of vertices (positions and normals, float64) and the step directions in, the block's
  bits packed 8 to a byte out;
- **bake's transfer rays** (:func:`transfer_blocks`): the runtime mesh, its albedo's luminance
  and the stratified directions scattered once; a block of vertices and their random turns
  (drawn on the client, in block order) in, the block's first-pass transfer and its rows of the
  bounce matrix out; the bounces run on the client.

A killed worker's tasks run again elsewhere (Dask's own recovery); a task's answer depends on
its arguments only, so the result is unchanged. Each stage's report gives workers, tasks, bytes
scattered / sent / received, seconds per task (median, max), the seconds outside tasks and the
workers' largest peak memory.
"""

import contextlib
import time

import numpy as np

from .errors import InputError

#: vertices per shadow task
SHADOW_BLOCK = 16_384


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

    def close(self):
        """Close the client (and a LocalCluster it started); a remote worker drops the scenes it
        keeps for meshprep (a full-resolution scene each) first."""
        try:
            if self.local is None:
                self.client.run(_forget, on_error="ignore")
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


def _forget():
    """On a worker: drop the scenes meshprep's tasks keep there."""
    from distributed import get_worker

    w = get_worker()
    for name in ("_meshprep_rays", "_meshprep_transfer", "_meshprep_cull"):
        w.__dict__.pop(name, None)


def _kept(name, key, build):
    """What ``build()`` makes, kept on this worker under ``name`` for the scattered data
    ``key`` — one at a time: a worker holds one full-resolution scene."""
    from distributed import get_worker

    cache = get_worker().__dict__.setdefault(name, {})
    if key not in cache:
        cache.clear()
        cache[key] = build()
    return cache[key]


def _gather(futures, progress=None):
    """The futures' results in their order, ``progress()`` after each one that completes."""
    from distributed import as_completed

    where = {f.key: k for k, f in enumerate(futures)}
    results = [None] * len(futures)
    for fut in as_completed(futures):
        results[where[fut.key]] = fut.result()
        if progress is not None:
            progress()
    return results


def _peak_rss_mb():
    """On a worker: its process's peak resident memory [MB] so far."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(peak / (2**20 if sys.platform == "darwin" else 2**10), 1)


def _task_report(cluster, tasks, scattered, sent, received, task_seconds, wall):
    """The cluster's figures for a report: workers, tasks, bytes, seconds per task and outside,
    and the workers' largest peak resident memory so far."""
    try:
        peaks = list(cluster.client.run(_peak_rss_mb, on_error="ignore").values())
    except Exception:  # a figure for the report only: never fail the stage over it
        peaks = []
    peaks = [p for p in peaks if isinstance(p, (int, float))]
    return {"scheduler": cluster.spec, "workers": cluster.workers, "tasks": int(tasks),
            "worker_peak_memory_mb": max(peaks) if peaks else None,
            "bytes_scattered": int(scattered), "bytes_sent": int(sent), "bytes_received": int(received),
            "task_seconds_median": round(float(np.median(task_seconds)), 4) if len(task_seconds) else 0.0,
            "task_seconds_max": round(float(np.max(task_seconds)), 4) if len(task_seconds) else 0.0,
            "seconds_outside_tasks": round(max(wall - sum(task_seconds) / max(cluster.workers, 1), 0.0), 3)}


def _worker_rays(key, parts):
    """The worker's Embree scene of ``parts`` (kept per scattered scene ``key``)."""
    from .mesh import Mesh
    from .rays import EmbreeRays

    return _kept("_meshprep_rays", key, lambda: EmbreeRays([Mesh(v, f) for v, f in parts], threads=1))


def _shadow_task(parts, key, V, N, L, offset):
    from .shading.shadows import shadow_bits

    t = time.perf_counter()
    bits, report = shadow_bits(V, N, L, _worker_rays(key, parts), offset)
    return np.packbits(bits, axis=1), report["shadow_rays"], time.perf_counter() - t


def shadow_bits(cluster, vertices, normals, sun_dirs, occluders, progress=None, block=SHADOW_BLOCK):
    """:func:`meshprep.shading.shadows.shadow_bits` on the cluster: the same bits.

    ``occluders`` : list of Mesh (None left out), as :class:`~meshprep.rays.EmbreeRays` takes
    them. Returns (bits (n_verts, n_steps) bool, report) — the single-process report's figures
    and the cluster's: workers, tasks, bytes sent and received, seconds per task (median, max)
    and the seconds spent outside tasks."""
    from . import tolerance

    t0 = time.perf_counter()
    meshes = [m for m in occluders if m is not None and m.n_faces]
    lo = np.min([m.vertices.min(axis=0) for m in meshes], axis=0)
    hi = np.max([m.vertices.max(axis=0) for m in meshes], axis=0)
    offset = tolerance.shadow_offset(float(np.max(hi - lo)))  # the facade's, from the same extent
    parts = [(np.ascontiguousarray(m.vertices), np.ascontiguousarray(m.faces)) for m in meshes]
    client = cluster.client
    [scattered] = client.scatter([parts], broadcast=True)
    V = np.asarray(vertices, np.float64)
    N = np.asarray(normals, np.float64)
    L = np.asarray(sun_dirs, np.float64)
    starts = list(range(0, len(V), block))
    futures = [client.submit(_shadow_task, scattered, scattered.key, V[s:s + block], N[s:s + block], L, offset,
                             pure=False) for s in starts]
    sent = sum(V[s:s + block].nbytes + N[s:s + block].nbytes + L.nbytes for s in starts)
    scene_bytes = sum(v.nbytes + f.nbytes for v, f in parts) * cluster.workers
    results = _gather(futures, progress)
    bits = np.zeros((len(V), len(L)), bool)
    cast, task_seconds, received = 0, [], 0
    for k, s in enumerate(starts):
        packed, n, sec = results[k]
        bits[s:s + block] = np.unpackbits(packed, axis=1, count=len(L)).astype(bool)
        cast += n
        task_seconds.append(sec)
        received += packed.nbytes
    scattered.release()
    seconds = time.perf_counter() - t0
    up = int((L[:, 2] > 0).sum())
    report = {"shadow_rays": int(cast), "skipped_sun_down": int((len(L) - up) * len(V)),
              "skipped_facing_away": int(len(V) * up - cast), "shadow_seconds": round(seconds, 3),
              "shadow_rays_per_second": round(cast / seconds, 1) if seconds > 0 else None,
              "ray_offset_m": float(offset),
              "shadow_cluster": _task_report(cluster, len(starts), scene_bytes, sent, received, task_seconds,
                                             seconds)}
    return bits, report


def _worker_transfer(key, ctx):
    """The worker's transfer context (face normals, tangent frames) and Embree scene of the
    runtime mesh, built once per scattered context ``key``."""
    from .mesh import Mesh
    from .rays import EmbreeRays
    from .shading.transfer import _face_normals, tangent_frames

    return _kept("_meshprep_transfer", key, lambda: (
        dict(ctx, face_n=_face_normals(ctx["V"], ctx["F"]), frames=tangent_frames(ctx["N"])),
        EmbreeRays([Mesh(ctx["V"], ctx["F"])], threads=1)))


def _transfer_task(ctx, key, start, stop, angles):
    from .shading.transfer import transfer_block

    t = time.perf_counter()
    full, rays = _worker_transfer(key, ctx)
    T0, M, n_sky, n_back = transfer_block(full, rays, start, stop, angles)
    return T0, M, n_sky, n_back, time.perf_counter() - t


def transfer_blocks(cluster, progress=None):
    """A ``map_blocks`` for :func:`meshprep.shading.transfer.sh_transfer` on ``cluster``; its
    figures (tasks, bytes, seconds per task) are left in ``map_blocks.report``."""

    def map_blocks(context, jobs):
        t0 = time.perf_counter()
        client = cluster.client
        [scattered] = client.scatter([context], broadcast=True)
        futures = [client.submit(_transfer_task, scattered, scattered.key, a, b, ang, pure=False) for a, b, ang in jobs]
        results = _gather(futures, progress)
        scattered.release()
        out = [r[:4] for r in results]
        ctx_bytes = sum(v.nbytes for v in context.values() if isinstance(v, np.ndarray)) * cluster.workers
        received = sum(r[0].nbytes + r[1].data.nbytes + r[1].indices.nbytes + r[1].indptr.nbytes for r in out)
        map_blocks.report = _task_report(cluster, len(jobs), ctx_bytes, sum(ang.nbytes + 16 for _, _, ang in jobs),
                                         received, [r[4] for r in results], time.perf_counter() - t0)
        return out

    map_blocks.report = {}
    return map_blocks


# -- cull: the sampler's ray batches ----------------------------------------------------------

def _worker_sampler(key, static):
    """The worker's visibility sampler (its Embree scene, faces' planes and facing classes,
    one thread), built once per scattered scene ``key`` from the client's arrays."""
    from .cull.caster import VisibilityCaster
    from .cull.sampler import VisibilitySampler

    def build():
        s = static
        caster = VisibilityCaster(s["V_all"], s["F_all"], s["n_model"], s["extent"], s["double_sided"], threads=1,
                                  box=s["box"])
        n_v = s["n_model_vertices"]
        return VisibilitySampler(caster, s["box"], s["windows"], s["V_all"][:n_v], s["F_all"][:s["n_model"]],
                                 s["neighbours"], s["seed"])

    return _kept("_meshprep_cull", key, build)


def _cull_task(static, key, kind, args, task, visible, visible_key, eyes):
    """One batch of the sampler on a worker: its rays cast against the worker's scene with
    every face's met-before bit cleared (so what the task lists depends on the task alone, not
    on which tasks the worker ran before); returns the task's (new faces, their eyes, rays),
    its front-hit counts per face (sparse), the rays sent on through back faces, Embree's
    seconds and the task's."""
    t = time.perf_counter()
    sampler = _worker_sampler(key, static)
    caster = sampler.caster
    if visible is not None:  # the faces visible as the phase began (and an adaptive task's faces' eyes)
        if getattr(sampler, "_visible_key", None) != visible_key:
            sampler.phase_visible = np.unpackbits(visible, count=caster.n_model).astype(bool)
            sampler._visible_key = visible_key
        sampler.state.visible = sampler.phase_visible
        if eyes is not None:
            sampler.state.eye[task[1]] = eyes
    else:
        sampler.state.visible = np.zeros(caster.n_model, bool)
    sc = caster._buffers(0)
    sc["word"][:] = caster.facing
    continued, embree = caster.continued, sc["embree_s"]
    faces, found_eyes, n = sampler._job(kind, args)[1](task)
    counts = sc["word"] >> 3
    hit = np.flatnonzero(counts).astype(np.int32)  # faces < 2^31 (Embree's own limit)
    return (faces.astype(np.int32), found_eyes, n, hit, counts[hit], caster.continued - continued,
            sc["embree_s"] - embree, time.perf_counter() - t)


class SamplerTasks:
    """cull's sampling batches as tasks on ``cluster``: the model, occluders, planes' inputs,
    neighbours, room and windows scattered to every worker once; a task sends its kind and
    arguments (a few numbers; for an adaptive phase its faces and their finders' eyes, and once
    a phase the visible faces packed 8 to a byte) and receives the faces it found with their
    eyes and its hit counts. The sampler merges the results in task order, as on one machine,
    so the kept faces are the same. Counts and timings are summed here for the report."""

    def __init__(self, cluster, V_all, F_all, n_model, n_model_vertices, extent, double_sided, box, windows,
                 neighbours, seed, progress=None):
        self.cluster = cluster
        self.progress = progress
        static = {"V_all": np.ascontiguousarray(V_all), "F_all": np.ascontiguousarray(F_all), "n_model": int(n_model),
                  "n_model_vertices": int(n_model_vertices), "extent": float(extent),
                  "double_sided": bool(double_sided), "box": box, "windows": list(windows),
                  "neighbours": np.ascontiguousarray(neighbours), "seed": int(seed)}
        self.n_model = int(n_model)
        [self.static] = cluster.client.scatter([static], broadcast=True)
        self.scattered = sum(v.nbytes for v in static.values() if isinstance(v, np.ndarray)) * cluster.workers
        self.hits = np.zeros(self.n_model, np.int64)
        self.continued = 0
        self.embree_seconds = 0.0
        self.task_seconds = []
        self.sent = 0
        self.received = 0
        self.t0 = time.perf_counter()

    def map(self, sampler, items):
        """The results of ``items`` ((kind, args, task) of :meth:`VisibilitySampler._map`), in
        their order, each as it is done (the merge runs while later tasks still do)."""
        client = self.cluster.client
        visible = None
        if any(kind != "corners" for kind, _, _ in items):  # the faces known as the phase began
            packed = np.packbits(sampler.phase_visible)
            [visible] = client.scatter([packed], broadcast=True)
            self.sent += packed.nbytes * self.cluster.workers
        futures = []
        for kind, args, task in items:
            eyes = np.ascontiguousarray(sampler.state.eye[task[1]]) if kind == "adaptive" else None
            known = visible if kind != "corners" else None
            futures.append(client.submit(_cull_task, self.static, self.static.key, kind, args, task, known,
                                         known.key if known is not None else None, eyes, pure=False))
            self.sent += 64 + (eyes.nbytes + task[1].nbytes if eyes is not None else 0)
        try:
            for fut in futures:
                faces, eyes, n, hit, counts, continued, embree, seconds = fut.result()
                self.hits[hit] += counts
                self.continued += continued
                self.embree_seconds += embree
                self.task_seconds.append(seconds)
                self.received += faces.nbytes + eyes.nbytes + hit.nbytes + counts.nbytes + 32
                faces = faces.astype(np.int64)
                if self.progress is not None:
                    self.progress(1)
                yield faces, eyes, n
        finally:
            if visible is not None:
                visible.release()

    def report(self):
        return _task_report(self.cluster, len(self.task_seconds), self.scattered, self.sent, self.received,
                            self.task_seconds, time.perf_counter() - self.t0)

    def close(self):
        self.static.release()


# -- lod: the band tiles ------------------------------------------------------------------------

def _piece_task(*args):
    from .lod import simplify_piece

    t = time.perf_counter()
    faces = simplify_piece(*args)
    return faces.astype(np.int32), time.perf_counter() - t


@contextlib.contextmanager
def _large_tasks():
    """Tasks that carry their data on purpose (so that the scheduler can run them again where a
    worker is lost, as it cannot for scattered data): Dask's advice against large graphs kept
    off the user's terminal."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sending large graph", category=UserWarning)
        yield


def _enforce_task(*args):
    """A tile (or a seam piece) of an enforced band, its measure included
    (:func:`meshprep.lod.enforce_piece`)."""
    from .lod import enforce_piece

    t = time.perf_counter()
    G, figures = enforce_piece(*args)
    return G.astype(np.int32), figures, time.perf_counter() - t


def _band_task(args, enforce, measure, max_faces):
    """A whole measured band on a worker: its simplification and its enforcement, the measure
    included (:func:`meshprep.lod.simplify_band`, its tiles on the machine's cores)."""
    import os

    from .lod import _band_process

    t = time.perf_counter()
    G, entry = _band_process(*args, enforce, measure, max_faces, os.cpu_count() or 1)
    return G.astype(np.int32), entry, time.perf_counter() - t


class _BandResult:
    """A band task's result as :func:`meshprep.lod.simplify_bands` waits for it."""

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
    otherwise a task a tile: called with a list of :func:`meshprep.lod.simplify_piece`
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
        self.executor = None  # a concurrent.futures face of the client, for the enforced tiles

    def __call__(self, pieces):
        t0 = time.perf_counter()
        with _large_tasks():
            futures = [self.cluster.client.submit(_piece_task, *a, pure=False) for a in pieces]
        self.sent += sum(x.nbytes for a in pieces for x in a if isinstance(x, np.ndarray))
        out = []
        for faces, seconds in _gather(futures, self.progress):
            out.append(faces.astype(np.int64))
            self.task_seconds.append(seconds)
            self.received += faces.nbytes
        self.wall += time.perf_counter() - t0
        return out

    @property
    def slots(self):
        """Enforced tiles waiting at most (:func:`meshprep.lod._tiles_at_once`): two a worker."""
        return 2 * max(self.cluster.workers, 1)

    def submit_tile(self, job):
        """An enforced tile (or seam piece) as a task, its measure and proof on the worker:
        :func:`meshprep.lod.enforce_piece` arguments in; a ``concurrent.futures`` future out."""
        t0 = time.perf_counter()
        if self.executor is None:
            self.executor = self.cluster.client.get_executor(pure=False)
        with _large_tasks():
            fut = self.executor.submit(_enforce_task, *job)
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

    def submit_band(self, args, enforce, measure, max_faces):
        """A measured band as one task (its measure then runs on the worker, not here): its
        vertices, faces, attributes, weights and error in, its faces and report figures out."""
        t0 = time.perf_counter()
        with _large_tasks():
            fut = self.cluster.client.submit(_band_task, args, enforce, measure, max_faces, pure=False)
        self.sent += sum(x.nbytes for x in args if isinstance(x, np.ndarray))
        self.wall += time.perf_counter() - t0
        return _BandResult(self, fut)

    def report(self):
        return _task_report(self.cluster, len(self.task_seconds), 0, self.sent, self.received, self.task_seconds,
                            self.wall)


# -- sky: the probes ---------------------------------------------------------------------------

def _probe_task(name, data, mapping, order):
    """One probe on a worker: its file's bytes written to the worker's own temporary file (the
    workers need not see the client's paths), read and encoded; an error names the client's
    file. Returns (image shape, encoding, seconds)."""
    import os
    import tempfile

    from .shading.sky import encode_probe
    from .shading.probes import read_probe

    t = time.perf_counter()
    suffix = os.path.splitext(name)[1]
    fd, tmp = tempfile.mkstemp(suffix=suffix, prefix="meshprep-probe-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        try:
            image = read_probe(tmp)
        except InputError as exc:
            raise InputError(str(exc).replace(tmp, name)) from None
        shape = image.shape
        enc = encode_probe(image, mapping, order)
    finally:
        os.unlink(tmp)
    return shape, enc, time.perf_counter() - t


def probe_encodings(cluster, paths, mapping, order, progress=None):
    """:func:`meshprep.shading.sky.encode_probe` of each probe file on ``cluster``, a task a
    probe (its bytes in, its SH and sun out): [(image shape, encoding)] in the files' order,
    and the cluster's figures."""
    t0 = time.perf_counter()
    client = cluster.client
    futures, sent = [], 0
    for path in paths:
        try:
            data = open(path, "rb").read()
        except OSError as exc:
            raise InputError(f"{path}: cannot read the probe ({exc.strerror or exc})") from None
        sent += len(data)
        futures.append(client.submit(_probe_task, str(path), data, mapping, order, pure=False))
    results = _gather(futures, progress)
    received = sum(enc["sh"].nbytes + 256 for _, enc, _ in results)
    return [(shape, enc) for shape, enc, _ in results], _task_report(
        cluster, len(paths), 0, sent, received, [s for _, _, s in results], time.perf_counter() - t0)
