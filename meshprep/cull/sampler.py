"""cull's from-region visibility sampler: rays from the box corners and from random box
points through the windows, then adaptive phases around the faces each phase found
(neighbourhood rays from the eye that found a face and from other eyes, and rays just past
their silhouette edges, after Guided Visibility Sampling, Wonka et al. 2006), until a
phase finds fewer new faces than a threshold.
"""

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from meshprep.core import tolerance
from meshprep.cull import kernels as rk
from meshprep.cull.caster import BATCH, view_pixels

#: rays of the random phase per window pixel (the default budget)
RAYS_PER_PIXEL = 40
#: neighbourhood rays per newly found face in an adaptive phase
ABS_RAYS = 24
#: points sampled just past each silhouette-candidate edge in an adaptive phase
EDGE_POINTS = 3
#: an adaptive phase is cut into at least this many tasks (if it has as many faces) ...
MIN_TASKS = 8
#: ... of at least this many faces each (a task's fixed cost is worth ~1000 rays)
MIN_TASK_FACES = 64
#: the last batches of the random phase and of an adaptive phase, cast in quarters so that no
#: thread waits long for the other
TAIL_BATCHES = 4


@dataclass
class SamplingState:
    visible: np.ndarray  # (n_model,) bool
    eye: np.ndarray  # (n_model, 3) float32: an eye that saw the face (local frame)
    phase: np.ndarray  # (n_model,) int16: phase that first found it, -1 never
    history: list = field(default_factory=list)
    hits: np.ndarray | None = None  # (n_model,) int64 after the run: rays whose first front hit it


def _tail_cuts(t, count, n, min_piece=0):
    """How task ``t`` of ``count`` (of size ``n``) is split: [(start, stop)] in 0..n, in
    quarters for the last TAIL_BATCHES tasks (when a quarter holds ``min_piece`` at least),
    so that the threads run out of work together at the end of a phase; else whole."""
    pieces = 4 if t >= count - TAIL_BATCHES and n >= 4 * min_piece else 1
    q = -(-n // pieces)
    return [(s, min(s + q, n)) for s in range(0, n, q)]


def _seed(*keys):
    """A uint32 seed for numba's generator from a tuple of ints (deterministic)."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0])


class VisibilitySampler:
    """From-region visibility sampling of a mesh seen from a box through windows.

    Parameters
    ----------
    caster : VisibilityCaster
    box_local : RoomBox in the local frame
    windows : list of Window, in the local frame (:func:`window_in_frame`)
    vertices, faces : the model's (local frame, float64; int64)
    neighbours : (n_model, 3) int64 — from :func:`face_neighbours`
    seed : int — same seed, same result
    record : list or None — when a list, every batch of rays cast is appended to it as
        (origins, directions) float32 (for benchmarks against raw Embree)
    """

    def __init__(self, caster, box_local, windows, vertices, faces, neighbours, seed=0, record=None, remote=None):
        if remote is not None and record is not None:
            raise ValueError("record: the rays of a cluster's tasks are cast on its workers, not recorded here")
        self.caster = caster
        self.remote = remote  # a cluster's tasks (meshprep.cull.tasks.SamplerTasks) instead of the caster's pool
        self.box = box_local
        self.windows = windows
        self.W = rk.window_table(windows)
        self.V = np.ascontiguousarray(vertices, np.float64)
        self.F = np.ascontiguousarray(faces, np.int64)
        self.neighbours = np.ascontiguousarray(neighbours, np.int64)
        self.seed = int(seed)
        self.record = record
        n = caster.n_model
        self.state = SamplingState(np.zeros(n, bool), np.zeros((n, 3), np.float32), np.full(n, -1, np.int16))
        self.n_visible = 0
        self.last_found = np.zeros(0, np.int64)  # the faces the last phase found, sorted
        self.phase_visible = self.state.visible  # the faces visible as an adaptive phase began
        self._jobs = {}
        self.eps = tolerance.EXACT * caster.extent
        self.tol = tolerance.PLANE * caster.extent

    def _cast(self, O, D, E, m):
        """Cast the first ``m`` rays; ``E`` gives their eyes: an (m, 3) array, or a function
        of ray indices (:meth:`_eyes`, for ray rows, which store no eyes)."""
        O, D = O[:m], D[:m]
        if self.record is not None:
            self.record.append((np.array(O, np.float32, order="C"), np.array(D, np.float32, order="C")))
        if m == 0:
            return np.zeros(0, np.int64), np.zeros((0, 3), np.float32), 0
        faces, rays, n = self.caster.cast_and_count(O, D, self.state.visible)
        eyes = E(rays) if callable(E) else E[rays]
        return faces, np.ascontiguousarray(eyes, np.float32), n

    def _merge(self, results, kind, t0):
        """Take in a phase's batch results in task order (while later batches still run):
        the first batch to list a face gives its eye — deterministic, however the threads
        interleave."""
        st = self.state
        phase_id = len(st.history)
        found = []
        rays = 0
        for faces, eyes, n_rays in results:
            rays += n_rays
            if not len(faces):
                continue
            new = ~st.visible[faces]
            f = faces[new]
            st.visible[f] = True
            st.eye[f] = eyes[new]
            st.phase[f] = phase_id
            found.append(f)
        found = np.sort(np.concatenate(found)) if found else np.zeros(0, np.int64)
        self.caster.rays_cast += rays
        self.n_visible += len(found)
        st.history.append({"phase": phase_id, "kind": kind, "rays": int(rays), "new_faces": len(found),
                           "visible_faces": int(self.n_visible), "seconds": round(time.perf_counter() - t0, 3)})
        self.last_found = found
        return len(found)

    def _rows(self, n):
        """This thread's reusable ray rows (:func:`~meshprep.cull.kernels.random_window_rays`): the flat
        buffer and its views origins, directions (float32 (n, 3)) and eye distances (n,)."""
        sc = self.caster._buffers(n)
        if sc.get("R") is None or len(sc["R"]) < n:
            sc["R"] = np.empty((max(n, BATCH), rk.ROW), np.float32)
        R = sc["R"][:n]
        return R.reshape(-1), R[:, 0:3], R[:, 4:7], R[:, 3]

    def _eyes(self, O, D, L):
        """The eyes of rays ``i`` of rows that store no eyes: each lies L before its window
        point, eps before the origin (float32 rows: within 1e-7 of L of the exact eye)."""
        eps = self.eps

        def eyes(i):
            return O[i] + (eps - L[i].astype(np.float64))[:, None] * D[i]

        return eyes

    # -- phases ------------------------------------------------------------------------------
    def first_phases(self, random_rays, stride=1, progress=None):
        """The corner phase and the random phase as one stream of tasks on the pool: the
        random phase needs nothing the corner phase finds, so no thread waits for the other
        between them. Each is merged (in task order: deterministic) and recorded as its own
        phase."""
        t0 = time.perf_counter()
        corners = ("corners", (stride,))
        random = ("random", (random_rays, len(self.state.history) + 1))
        corner_tasks, random_tasks = self._job(*corners)[0], self._job(*random)[0]
        if self.remote is not None:
            # a cluster's tasks list every face they hit that is not known when they start, and
            # send it back: the random phase waits for the corners' faces (most of what it hits),
            # so it lists and sends only what they missed (the merge is the same either way)
            self._merge(self._map([corners + (t,) for t in corner_tasks]), "corners", t0)
            if progress:
                progress(1)
            self.phase_visible = self.state.visible.copy()
            self._merge(self._map([random + (t,) for t in random_tasks]), "random", time.perf_counter())
            if progress:
                progress(1)
            return
        results = self._map([corners + (t,) for t in corner_tasks] + [random + (t,) for t in random_tasks])
        self._merge(itertools.islice(results, len(corner_tasks)), "corners", t0)
        if progress:
            progress(1)
        self._merge(results, "random", time.perf_counter())
        if progress:
            progress(1)

    def _corner_work(self, stride=1):
        """Tasks and job of the corner phase: the views from the eight box corners (the
        extremes of the room) through every window at its pixel resolution — the same rays
        as a validation view from a corner, so nothing a corner sees at a pixel centre is
        ever removed."""
        corners = self.box.corners()
        tasks = []
        for c in range(8):
            for wi, w in enumerate(self.windows):
                if float((w.origin - corners[c]) @ w.normal) >= -self.tol:
                    continue  # a corner in (or behind) the window's plane sees nothing through it
                n = view_pixels(w, stride)
                tasks += [(c, wi, s, min(BATCH, n - s)) for s in range(0, n, BATCH)]

        def job(task):
            c, wi, start, n = task
            w = self.windows[wi]
            flat, O, D, _ = self._rows(n)
            rk.pixel_rays(self.W, wi, w.pixels[0], w.pixels[1], stride, start, n, corners[c], self.eps, flat)
            return self._cast(O, D, np.broadcast_to(corners[c].astype(np.float32), O.shape), n)

        return tasks, job

    def _random_work(self, n_rays, phase_id):
        """Tasks and job of the random phase (``phase_id`` seeds it): ``n_rays`` rays from
        uniform points in the box through uniform points on the windows (shared out by
        window area)."""
        areas = np.array([w.area for w in self.windows])
        per = np.floor(n_rays * areas / areas.sum()).astype(int)
        batches = [(wi, b, min(BATCH, n - s)) for wi, n in enumerate(per) for b, s in enumerate(range(0, n, BATCH))]
        # the last batches built and cast in quarters (the same rays): _tail_cuts
        tasks = []
        for t, (wi, b, n) in enumerate(batches):
            seed = _seed(self.seed, phase_id, wi, b)
            tasks += [(wi, seed, s, e - s, n) for s, e in _tail_cuts(t, len(batches), n)]
        lo = np.asarray(self.box.min, np.float64)
        size = np.asarray(self.box.size, np.float64)

        def job(task):
            wi, seed, first, n, batch = task
            flat, O, D, L = self._rows(n)
            m = rk.random_window_rays(seed, first, n, batch, lo, size, self.W, wi, self.eps, self.tol, flat)
            return self._cast(O, D, self._eyes(O, D, L), m)

        return tasks, job

    def adaptive_phase(self, faces, abs_rays=ABS_RAYS, abs_finder=2, edge_points=EDGE_POINTS, edge_random_eyes=4):
        """Rays around ``faces`` (found by the previous phase): ``abs_rays`` per face toward
        random points of the face enlarged up to twofold (``abs_finder`` from the eye that
        found it, the rest from random eyes that see the point through a random window
        point), and, past each silhouette-candidate edge (a boundary, a neighbour not found
        yet, or a neighbour that turns its back on a box corner that sees the face),
        ``edge_points`` points just outside the edge seen from the finder's eye, the eight
        box corners and ``edge_random_eyes`` such random eyes."""
        t0 = time.perf_counter()
        faces = np.asarray(faces, np.int64)
        phase_id = len(self.state.history)
        per_face = abs_rays + 3 * edge_points * (9 + edge_random_eyes)
        # at most one batch per task, and at least MIN_TASKS tasks (when there are as many
        # faces), so that a small phase still keeps every thread busy, but none of fewer than
        # MIN_TASK_FACES faces; the split depends on the faces only, never on the thread
        # count, so neither does the result
        step = max(1, min(BATCH // per_face, max(MIN_TASK_FACES, -(-len(faces) // MIN_TASKS))))
        spans = [(s, min(s + step, len(faces))) for s in range(0, len(faces), step)]
        # the last tasks in quarters of MIN_TASK_FACES faces at least: _tail_cuts
        cut = [(a + s, a + e2) for t, (a, e) in enumerate(spans)
               for s, e2 in _tail_cuts(t, len(spans), e - a, MIN_TASK_FACES)]
        tasks = [(b, faces[a:e]) for b, (a, e) in enumerate(cut)]
        self.phase_visible = self.state.visible.copy()  # as the phase began: the merge updates it meanwhile
        kind = ("adaptive", (phase_id, abs_rays, abs_finder, edge_points, edge_random_eyes))
        return self._merge(self._map([kind + (t,) for t in tasks]), "adaptive", t0)

    def _adaptive_job(self, phase_id, abs_rays, abs_finder, edge_points, edge_random_eyes):
        """The job of an adaptive phase (:meth:`adaptive_phase`): a task (b, faces) gives the
        rays around those faces, seeded by (seed, phase, b), seen against the faces visible as
        the phase began (:attr:`phase_visible`) and the eyes that found them."""
        corners = self.box.corners()
        per_face = abs_rays + 3 * edge_points * (9 + edge_random_eyes)
        lo = np.asarray(self.box.min, np.float64)
        size = np.asarray(self.box.size, np.float64)

        def job(task):
            b, f = task
            flat, O, D, L = self._rows(len(f) * per_face + 8)  # + 8: the kernel's whole vectors
            m = rk.adaptive_rays(_seed(self.seed, phase_id, b), f, self.V, self.F, self.state.eye, self.neighbours,
                                 self.caster.normals, self.phase_visible, lo, size, corners, self.W, abs_rays,
                                 abs_finder, edge_points, edge_random_eyes, self.eps, flat)
            return self._cast(O, D, self._eyes(O, D, L), m)

        return job

    def _job(self, kind, args):
        """(tasks, job) of a phase's kind ("corners", "random", "adaptive") and arguments, made
        once: the job casts one task's rays and returns (new faces, their eyes, rays cast). A
        cluster's workers make the same jobs from the same arguments."""
        key = (kind, args)
        if key not in self._jobs:
            if kind == "adaptive":
                self._jobs = {k: v for k, v in self._jobs.items() if k[0] != "adaptive"}  # one phase at a time
                self._jobs[key] = (None, self._adaptive_job(*args))
            else:
                self._jobs[key] = (self._corner_work if kind == "corners" else self._random_work)(*args)
        return self._jobs[key]

    def _map(self, items):
        """(kind, args, task) items through their jobs, on the caster's threads or the
        cluster's workers: an iterator of the results in item order."""
        if self.remote is not None:
            return self.remote.map(self, items)
        return self.caster.map(lambda it: self._job(it[0], it[1])[1](it[2]), items)

    def run(self, random_rays, min_new=1, max_phases=64, max_rays=None, progress=None):
        """Corner phase, random phase, then adaptive phases (the first around everything
        found so far, then around each phase's new faces) until one finds fewer than
        ``min_new`` new faces, or ``max_phases`` / ``max_rays`` is reached."""
        self.first_phases(random_rays, progress=progress)
        around = np.flatnonzero(self.state.phase >= 0)
        while len(self.state.history) < max_phases and len(around):
            new = self.adaptive_phase(around)
            if progress:
                progress(1)
            if new < min_new or (max_rays is not None and self.caster.rays_cast >= max_rays):
                break
            around = self.last_found
        self.state.hits = self.caster.hit_counts() if self.remote is None else self.remote.hits
        return self.state
