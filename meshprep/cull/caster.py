"""cull's ray caster: the model (and occluders) in one Embree scene in the room's frame,
first-hit queries single- or double-sided, hit counts per face kept per worker thread.

The viewer renders single-sided (back faces culled), the way the runtime draws the baked
buffers: a ray that meets a face from behind goes on through it, both in the sampler and
in the validation. ``double_sided`` counts hits on either side.
"""

import threading
import time

import numpy as np

from meshprep.core import tolerance
from meshprep.core.rays import embree_scene, resolve_threads
from meshprep.cull import kernels as rk
from meshprep.cull.exact import face_planes, facing_classes
from meshprep.infra.executors import Threads

#: rays per Embree call (one task on the thread pool)
BATCH = 262_144  # = 64 x kernels.STRATA², one stratified random batch


def window_in_frame(window, shift):
    """The :class:`~meshprep.core.room.Window` moved into the local frame (origin - ``shift``)."""
    from meshprep.core.room import Window

    return Window(np.asarray(window.origin, np.float64) - shift, np.asarray(window.u, np.float64),
                  np.asarray(window.v, np.float64), tuple(window.pixels), window.name)


def view_pixels(window, stride=1):
    """Pixels of one view through ``window`` on a grid of ``stride``."""
    w, h = window.pixels
    return (-(-w // stride)) * (-(-h // stride))


class VisibilityCaster:
    """Embree scene of the mesh (and occluders) in the local frame, with single- or
    double-sided first-hit queries in batches on a thread pool.

    Faces ``0 .. n_model-1`` are the model's; the rest are occluders (they block rays and
    are never counted). Each worker thread keeps its own hit counters (summed by
    :meth:`hit_counts`), so no two threads write to one array. A caster serves one sampling
    run: a thread lists a face at its first hit on it only (:func:`~meshprep.cull.kernels.reduce_hits`).
    """

    def __init__(self, vertices_local, faces, n_model, extent, double_sided=False, threads=None, box=None):
        self.scene = embree_scene([(vertices_local, faces)])
        self.n_model = int(n_model)
        self.normals, self.corner = face_planes(vertices_local, faces)
        self.normals32 = self.normals.astype(np.float32)
        if double_sided:
            self.facing = np.zeros(len(faces), np.int8)  # every hit counts
        elif box is not None:  # ``box``: the eyes' box in the local frame
            self.facing = facing_classes(vertices_local, faces, box, tolerance.EXACT * extent)
        else:
            self.facing = np.ones(len(faces), np.int8)
        self.extent = float(extent)
        self.double_sided = bool(double_sided)
        self.threads = resolve_threads(threads)
        self.pool = Threads(self.threads) if self.threads > 1 else None
        # Embree builds its BVH at the first query: pay it here, not in the first phase
        self.scene.run(np.zeros((1, 3), np.float32), np.full((1, 3), 0.577, np.float32))
        self.rays_cast = 0
        self.continued = 0  # rays sent on through a back face
        self._local = threading.local()
        self._scratch = []
        self._lock = threading.Lock()

    def close(self):
        if self.pool is not None:
            self.pool.close()

    def _buffers(self, n):
        sc = getattr(self._local, "scratch", None)
        if sc is None:
            # this thread's word per face: facing class, a met-before bit, front-hit count
            sc = {"word": self.facing.astype(np.int32), "new_face": np.empty(0, np.int64),
                  "new_ray": np.empty(0, np.int64), "back": np.empty(0, np.int64), "embree_s": 0.0}
            self._local.scratch = sc
            with self._lock:
                self._scratch.append(sc)
        if len(sc["back"]) < n:
            for key in ("new_face", "new_ray", "back"):
                sc[key] = np.empty(max(n, BATCH), np.int64)
            sc["ids"] = np.arange(max(n, BATCH), dtype=np.int64)  # ray indices 0 .. n-1
        return sc

    def hit_counts(self):
        """(n_model,) int64: rays whose first front hit is each face, over every thread."""
        total = np.zeros(self.n_model, np.int64)
        for sc in self._scratch:
            rk.add_counts(sc["word"], total)
        return total

    def embree_seconds(self):
        """Thread-seconds spent inside Embree's ``run`` by :meth:`cast_and_count`, over every
        thread (the rest of a worker's time is the sampler's own work)."""
        return sum(sc["embree_s"] for sc in self._scratch)

    def _run(self, sc, O, D):
        t = time.perf_counter()
        prim = self.scene.run(O, D)
        sc["embree_s"] += time.perf_counter() - t
        return prim

    def _continue(self, O, D, prim, back):
        """Origins and directions just past the back faces ``prim[back]`` were met on."""
        O2 = np.empty((len(back), 3), np.float32)
        D2 = np.empty((len(back), 3), np.float32)
        rk.advance(O, D, prim, back, self.normals, self.corner, self.extent, O2, D2)
        self.continued += len(back)
        return O2, D2

    def cast_and_count(self, O, D, known, rounds=8):
        """Cast rays (float32 (n, 3), local frame; any strides), count front hits per face,
        and return (the faces hit that are not ``known`` yet, the index of the first ray
        that hit each, rays cast)."""
        n = len(O)
        sc = self._buffers(n)
        prim = self._run(sc, O, D)
        ids = sc["ids"][:n]
        k, nb_ = rk.reduce_hits(prim, ids, D, sc["word"], self.normals32, self.n_model, known,
                                sc["new_face"], sc["new_ray"], sc["back"])
        if nb_ == 0:  # the usual case: no ray met a back face
            return sc["new_face"][:k].copy(), sc["new_ray"][:k].copy(), n
        faces_out, rays_out = [], []
        for r in range(rounds + 1):
            if r:
                k, nb_ = rk.reduce_hits(prim, ids, D, sc["word"], self.normals32, self.n_model, known,
                                        sc["new_face"], sc["new_ray"], sc["back"])
            faces_out.append(sc["new_face"][:k].copy())
            rays_out.append(sc["new_ray"][:k].copy())
            if nb_ == 0 or r == rounds:
                break
            back = sc["back"][:nb_].copy()
            O, D = self._continue(O, D, prim, back)
            ids = ids[back]
            prim = self._run(sc, O, D)
        return np.concatenate(faces_out), np.concatenate(rays_out), n

    def map(self, job, tasks):
        """``job(task)`` over ``tasks`` on the pool: an iterator of the results in task
        order, each as soon as it (and those before it) are done. A single task goes to the
        pool too: only the workers keep per-face words."""
        if self.pool is None:
            return (job(t) for t in tasks)
        return self.pool.imap(job, tasks)
