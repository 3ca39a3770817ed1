"""bake's rays as tasks on an executor (a Dask cluster, :mod:`meshprep.infra.cluster`), with
the same answers as the single process:

- **shadow rays** (:func:`shadow_bits`): the full-resolution occluders scattered once; a block
  of vertices (positions and normals, float64) and the step directions in, the block's bits
  packed 8 to a byte out;
- **transfer rays** (:func:`transfer_blocks`): the runtime mesh and its albedo's luminance
  scattered once a pass; a block of vertices, their random turns and group keys (drawn on the
  client, in block order) and the pass's stratified directions in, the block's transfer and
  rows of the bounce matrix by group (and the groups' shares) out; the bounces, the noise and
  the choice of the adaptive pass's vertices run on the client.
"""

import time

import numpy as np

from meshprep.bake.shadows import shadow_bits as shadow_bits_here
from meshprep.bake.transfer import _face_normals, tangent_frames, transfer_block
from meshprep.core import tolerance
from meshprep.core.mesh import Mesh
from meshprep.core.rays import EmbreeRays
from meshprep.infra.executors import kept, task_report

#: vertices per shadow task
SHADOW_BLOCK = 16_384


def _worker_rays(key, parts):
    """The worker's Embree scene of ``parts`` (kept per scattered scene ``key``)."""

    return kept("_meshprep_rays", key, lambda: EmbreeRays([Mesh(v, f) for v, f in parts], threads=1))


def _shadow_task(parts, key, V, N, L, offset):
    t = time.perf_counter()
    bits, report = shadow_bits_here(V, N, L, _worker_rays(key, parts), offset)
    return np.packbits(bits, axis=1), report["shadow_rays"], time.perf_counter() - t


def shadow_bits(cluster, vertices, normals, sun_dirs, occluders, progress=None, block=SHADOW_BLOCK):
    """:func:`meshprep.bake.shadows.shadow_bits` on ``cluster``: the same bits.

    ``occluders`` : list of Mesh (None left out), as :class:`~meshprep.core.rays.EmbreeRays` takes
    them. Returns (bits (n_verts, n_steps) bool, report) — the single-process report's figures
    and the cluster's: workers, tasks, bytes sent and received, seconds per task (median, max)
    and the seconds spent outside tasks."""
    t0 = time.perf_counter()
    meshes = [m for m in occluders if m is not None and m.n_faces]
    lo = np.min([m.vertices.min(axis=0) for m in meshes], axis=0)
    hi = np.max([m.vertices.max(axis=0) for m in meshes], axis=0)
    offset = tolerance.shadow_offset(float(np.max(hi - lo)))  # the facade's, from the same extent
    parts = [(np.ascontiguousarray(m.vertices), np.ascontiguousarray(m.faces)) for m in meshes]
    scattered = cluster.scatter(parts)
    V = np.asarray(vertices, np.float64)
    N = np.asarray(normals, np.float64)
    L = np.asarray(sun_dirs, np.float64)
    starts = list(range(0, len(V), block))
    futures = [cluster.submit(_shadow_task, scattered, scattered.key, V[s:s + block], N[s:s + block], L, offset)
               for s in starts]
    sent = sum(V[s:s + block].nbytes + N[s:s + block].nbytes + L.nbytes for s in starts)
    scene_bytes = sum(v.nbytes + f.nbytes for v, f in parts) * cluster.workers
    results = cluster.gather(futures, progress)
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
              "shadow_cluster": task_report(cluster, len(starts), scene_bytes, sent, received, task_seconds,
                                             seconds)}
    return bits, report


def _worker_transfer(key, ctx):
    """The worker's transfer context (face normals, tangent frames) and Embree scene of the
    runtime mesh, built once per scattered context ``key``."""

    return kept("_meshprep_transfer", key, lambda: (
        dict(ctx, face_n=_face_normals(ctx["V"], ctx["F"]), frames=tangent_frames(ctx["N"])),
        EmbreeRays([Mesh(ctx["V"], ctx["F"])], threads=1)))


def _transfer_task(ctx, key, verts, angles, local, keys):
    t = time.perf_counter()
    full, rays = _worker_transfer(key, ctx)
    return (*transfer_block(full, rays, verts, angles, local, keys), time.perf_counter() - t)


def transfer_blocks(cluster, progress=None):
    """A ``map_blocks`` for :func:`meshprep.bake.transfer.sh_transfer` on ``cluster``; its
    figures (tasks, bytes, seconds per task) are left in ``map_blocks.report``."""

    def map_blocks(context, jobs):
        t0 = time.perf_counter()
        scattered = cluster.scatter(context)
        futures = [cluster.submit(_transfer_task, scattered, scattered.key, *job) for job in jobs]
        results = cluster.gather(futures, progress)
        scattered.release()
        out = [r[:5] for r in results]
        ctx_bytes = sum(v.nbytes for v in context.values() if isinstance(v, np.ndarray)) * cluster.workers
        received = sum(r[0].nbytes + r[1].data.nbytes + r[1].indices.nbytes + r[1].indptr.nbytes + r[2].nbytes
                       for r in out)
        sent = sum(ang.nbytes + local.nbytes + keys.nbytes + getattr(verts, "nbytes", 16)
                   for verts, ang, local, keys in jobs)
        report = task_report(cluster, len(jobs), ctx_bytes, sent, received, [r[5] for r in results],
                             time.perf_counter() - t0)
        if map_blocks.report:  # a second pass (the adaptive rays): the counts add up, the times are the last pass's
            for k in ("tasks", "bytes_scattered", "bytes_sent", "bytes_received"):
                report[k] += map_blocks.report[k]
            report["passes"] = map_blocks.report.get("passes", 1) + 1
        map_blocks.report = report
        return out

    map_blocks.report = {}
    return map_blocks
