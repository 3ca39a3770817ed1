"""cull's sampling batches as tasks on an executor (a Dask cluster,
:mod:`meshprep.infra.cluster`): the model and occluders, neighbours, room and windows scattered
once; a task is one batch of a phase (its kind and a few numbers; for an adaptive phase its faces
and their finders' eyes, and once a phase the visible faces packed 8 to a byte), its rays cast
with every face's met-before bit cleared, so what it lists depends on the task alone; out: the
faces it found with their eyes and its front-hit counts per face. The client merges the results
in task order, as the threads' are merged: the same kept faces.
"""

import time

import numpy as np

from meshprep.cull.caster import VisibilityCaster
from meshprep.cull.sampler import VisibilitySampler
from meshprep.infra.executors import kept, task_report


def _worker_sampler(key, static):
    """The worker's visibility sampler (its Embree scene, faces' planes and facing classes,
    one thread), built once per scattered scene ``key`` from the client's arrays."""

    def build():
        s = static
        caster = VisibilityCaster(s["V_all"], s["F_all"], s["n_model"], s["extent"], s["double_sided"], threads=1,
                                  box=s["box"])
        n_v = s["n_model_vertices"]
        return VisibilitySampler(caster, s["box"], s["windows"], s["V_all"][:n_v], s["F_all"][:s["n_model"]],
                                 s["neighbours"], s["seed"])

    return kept("_meshprep_cull", key, build)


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
        self.static = cluster.scatter(static)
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
        visible = None
        if any(kind != "corners" for kind, _, _ in items):  # the faces known as the phase began
            packed = np.packbits(sampler.phase_visible)
            visible = self.cluster.scatter(packed)
            self.sent += packed.nbytes * self.cluster.workers
        futures = []
        for kind, args, task in items:
            eyes = np.ascontiguousarray(sampler.state.eye[task[1]]) if kind == "adaptive" else None
            known = visible if kind != "corners" else None
            futures.append(self.cluster.submit(_cull_task, self.static, self.static.key, kind, args, task, known,
                                               known.key if known is not None else None, eyes))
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
        return task_report(self.cluster, len(self.task_seconds), self.scattered, self.sent, self.received,
                            self.task_seconds, time.perf_counter() - self.t0)

    def close(self):
        self.static.release()
