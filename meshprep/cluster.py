"""Past one machine: the heavy loops as dask.distributed tasks, with the same answer as on one
core.

``--scheduler local[:N]`` starts a LocalCluster of N worker processes (one thread each) on this
machine; ``--scheduler ADDRESS`` (``tcp://host:8786``) joins a running scheduler. Data moves by
scatter: the full-resolution occluders go to every worker once (broadcast); each task sends a
block of vertices (positions and normals, float64) and the step directions, and receives the
block's shadow bits packed 8 to a byte. A worker builds its Embree scene once per scattered
scene (cached on the worker, not per task); every worker builds it from the same arrays, so
the rays and their answers are those of the single-process run, bit for bit.

bake's transfer rays go the same way: the runtime mesh, its albedo's luminance and the
stratified directions scattered once, a block of vertices and their random turns (drawn on the
client, in block order) in, the block's first-pass transfer and its rows of the bounce matrix
out; the bounces run on the client.

Done so far: bake's shadow bits and transfer. Not yet: lod's tiles, cull's ray batches and the
sky's per-probe work.
"""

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


def _forget():
    """On a worker: drop the scenes meshprep's tasks keep there."""
    from distributed import get_worker

    w = get_worker()
    for name in ("_meshprep_rays", "_meshprep_transfer"):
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


def _task_report(cluster, tasks, scattered, sent, received, task_seconds, wall):
    """The cluster's figures for a report: workers, tasks, bytes, seconds per task and outside."""
    return {"scheduler": cluster.spec, "workers": cluster.workers, "tasks": int(tasks),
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
