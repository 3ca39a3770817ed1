"""Room visibility culling: remove every face that no point of the room box can see through
a window, and measure what that removal costs in pixels.

Three passes, cheapest and exact first:

1. **back-facing** — a face whose plane has all 8 box corners behind it (by more than a
   scale-aware epsilon) is back-facing from every eye in the box;
2. **outside the shafts** — a face with all three corners behind one bounding plane of the
   shaft from the box through each window (``room.shaft``) cannot be reached by any
   segment from the box through a window;
3. **occluded** — from-region visibility sampling with Embree: rays from the box corners and
   from random box points through the windows, then adaptive phases around the faces each
   phase found (neighbourhood rays from the eye that found a face and from other eyes, and
   rays just past their silhouette edges from the box corners, after Guided Visibility
   Sampling, Wonka et al. 2006), until a phase finds fewer new faces than a threshold. A
   ring of ``k`` vertex-adjacent faces around the faces found is kept as a safety margin.

The viewer renders single-sided (back faces culled), the way the runtime draws the baked
buffers: a ray that meets a face from behind goes on through it, both in the sampler and in
the validation. ``double_sided`` turns the back-face pass off and counts hits on either side.

Everything is computed in a frame centred on the room box (float64), and Embree gets
float32 coordinates in that frame, so that georeferenced scenes (10^6 m) cull the same as at
the origin.
"""

import itertools
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from . import raykernels as rk
from .mesh import weld_arrays

#: rays per Embree call (one task on the thread pool)
BATCH = 262_144  # = 64 x raykernels.STRATA², one stratified random batch
#: rays of the random phase per window pixel (the stage's default budget)
RAYS_PER_PIXEL = 40
#: rays of the random phase when called without a budget
RANDOM_RAYS = 32_000_000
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
#: passes that remove faces, in order; the report and the pictures use these names
PASSES = ("backface", "shaft", "occluded")


# ---------------------------------------------------------------------------------------------
# exact passes


def scale_epsilon(box, vertices):
    """Distance tolerance [m] for the exact tests: 1e-6 of the scene's extent (box and mesh)."""
    lo = np.minimum(np.min(vertices, axis=0), box.min)
    hi = np.maximum(np.max(vertices, axis=0), box.max)
    return 1e-6 * float(np.max(hi - lo))


def face_planes(vertices, faces):
    """Unit normals (n_faces, 3) and first corners (n_faces, 3) of each face; degenerate
    faces get a zero normal (they are never removed by a plane test)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    n[~ok] = 0.0
    return n, a


def backfacing(vertices, faces, box, eps, chunk=1 << 20):
    """(n_faces,) bool: faces whose plane has every corner of ``box`` behind it by more
    than ``eps`` [m]. Exact and conservative (a face seen edge-on from a corner is kept)."""
    corners = box.corners()
    out = np.zeros(len(faces), bool)
    for s in range(0, len(faces), chunk):
        n, a = face_planes(vertices, faces[s:s + chunk])
        # signed distance of every corner to every plane: (c - a)·n = c·n - a·n
        dist = n @ corners.T - np.einsum("ij,ij->i", n, a)[:, None]
        out[s:s + chunk] = np.all(dist < -eps, axis=1) & np.any(n != 0, axis=1)
    return out


def facing_classes(vertices, faces, box, eps, chunk=1 << 20):
    """(n_faces,) int8 per face: 0 when every point of ``box`` sees its front, 2 when none
    does, 1 when its plane cuts the box (within ``eps`` [m]) or it is degenerate. A ray
    from an eye in the box meets a class-0 face from the front and a class-2 face from
    behind, whatever its direction: only class 1 needs the per-ray test."""
    corners = box.corners()
    out = np.ones(len(faces), np.int8)
    for s in range(0, len(faces), chunk):
        n, a = face_planes(vertices, faces[s:s + chunk])
        dist = n @ corners.T - np.einsum("ij,ij->i", n, a)[:, None]
        ok = np.any(n != 0, axis=1)
        cls = out[s:s + chunk]
        cls[ok & np.all(dist > eps, axis=1)] = 0
        cls[ok & np.all(dist < -eps, axis=1)] = 2
    return out


def outside_shafts(vertices, faces, shafts, eps, chunk=1 << 20):
    """(n_faces,) bool: faces that lie entirely behind one bounding plane of every shaft
    (so that no segment from the box through any window reaches them)."""
    out = np.ones(len(faces), bool)
    for shaft in shafts:
        P = shaft.planes
        for s in range(0, len(faces), chunk):
            f = faces[s:s + chunk]
            behind = np.ones((len(f), len(P)), bool)
            for k in range(3):
                behind &= (vertices[f[:, k]] @ P[:, :3].T + P[:, 3]) < -eps
            out[s:s + chunk] &= behind.any(axis=1)
    return out


def room_inside_model(mesh, box):
    """Whether the room box's centre lies inside the model: rays from it in 26 directions
    all meet a face, and nearly all (24 or more) from behind. A room inside a closed
    building or rock sees nothing through its windows: bad input, not a cull."""
    from .rays import EmbreeRays

    d = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                 np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = EmbreeRays([mesh])
    try:
        hits = rays.first_hits(np.broadcast_to(np.asarray(box.center, np.float64), d.shape), d)
    finally:
        rays.close()
    if not hits["hit"].all():
        return False
    n, _ = face_planes(mesh.vertices, mesh.faces[hits["prim"]])
    return int((np.einsum("ij,ij->i", n, d) > 0).sum()) >= 24


# ---------------------------------------------------------------------------------------------
# adjacency


def face_neighbours(faces_welded):
    """(n_faces, 3) int64: the face across edge k (corners k, k+1) of each face, -1 on a
    boundary. Where more than two faces share an edge, each is paired with the next one
    around the sorted list (every non-manifold fan stays connected)."""
    n = len(faces_welded)
    a = faces_welded.reshape(-1)
    b = faces_welded[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo.astype(np.int64) * (int(faces_welded.max()) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    nb = np.full(3 * n, -1, np.int64)
    same = np.flatnonzero(ks[1:] == ks[:-1])
    # pair each half-edge with its successor in the run, and the last with the first
    first = np.ones(len(ks), bool)
    first[1:] = ks[1:] != ks[:-1]
    run_start = np.maximum.accumulate(np.where(first, np.arange(len(ks)), 0))
    nb[order[same]] = order[same + 1] // 3
    last = np.ones(len(ks), bool)
    last[:-1] = ks[1:] != ks[:-1]
    wrap = last & ~first  # runs of two or more: the last half-edge points back at the first
    nb[order[wrap]] = order[run_start[wrap]] // 3
    return nb.reshape(n, 3)


def ring(faces_welded, seed_mask, k, allowed=None):
    """Faces within ``k`` vertex-adjacent steps of ``seed_mask`` (a superset of it),
    restricted to ``allowed`` when given."""
    mask = seed_mask.copy()
    if k <= 0:
        return mask
    n_v = int(faces_welded.max()) + 1
    for _ in range(k):
        touched = np.zeros(n_v, bool)
        touched[faces_welded[mask].reshape(-1)] = True
        grown = touched[faces_welded].any(axis=1)
        if allowed is not None:
            grown &= allowed
        if (grown == mask).all():
            break
        mask = grown | mask
    return mask


# ---------------------------------------------------------------------------------------------
# ray casting through the windows


def window_in_frame(window, shift):
    """The :class:`~meshprep.room.Window` moved into the local frame (origin - ``shift``)."""
    from .room import Window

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
    run: a thread lists a face at its first hit on it only (:func:`raykernels.reduce_hits`).
    """

    def __init__(self, vertices_local, faces, n_model, extent, double_sided=False, threads=None, box=None):
        import threading

        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(vertices_local, np.float32),
                     np.ascontiguousarray(faces, np.int32))
        self.n_model = int(n_model)
        self.normals, self.corner = face_planes(vertices_local, faces)
        self.normals32 = self.normals.astype(np.float32)
        if double_sided:
            self.facing = np.zeros(len(faces), np.int8)  # every hit counts
        elif box is not None:  # ``box``: the eyes' box in the local frame
            self.facing = facing_classes(vertices_local, faces, box, 1e-6 * extent)
        else:
            self.facing = np.ones(len(faces), np.int8)
        self.extent = float(extent)
        self.double_sided = bool(double_sided)
        self.threads = threads or min(2, os.cpu_count() or 1)
        self.pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        # Embree builds its BVH at the first query: pay it here, not in the first phase
        self.scene.run(np.zeros((1, 3), np.float32), np.full((1, 3), 0.577, np.float32))
        self.rays_cast = 0
        self.continued = 0  # rays sent on through a back face
        self._local = threading.local()
        self._scratch = []
        self._lock = threading.Lock()

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()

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
        return self.pool.map(job, tasks)


# ---------------------------------------------------------------------------------------------
# the sampler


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

    def __init__(self, caster, box_local, windows, vertices, faces, neighbours, seed=0, record=None):
        self.caster = caster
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
        self.eps = 1e-6 * caster.extent
        self.tol = 1e-9 * caster.extent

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
        """This thread's reusable ray rows (:func:`raykernels.random_window_rays`): the flat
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
        corner_tasks, corner_job = self._corner_work(stride)
        random_tasks, random_job = self._random_work(random_rays, len(self.state.history) + 1)
        tasks = [(corner_job, t) for t in corner_tasks] + [(random_job, t) for t in random_tasks]
        results = self.caster.map(lambda jt: jt[0](jt[1]), tasks)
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
        corners = self.box.corners()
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
        st = self.state
        visible = st.visible.copy()  # as the phase began: the merge updates st.visible meanwhile
        lo = np.asarray(self.box.min, np.float64)
        size = np.asarray(self.box.size, np.float64)

        def job(task):
            b, f = task
            flat, O, D, L = self._rows(len(f) * per_face + 8)  # + 8: the kernel's whole vectors
            m = rk.adaptive_rays(_seed(self.seed, phase_id, b), f, self.V, self.F, st.eye, self.neighbours,
                                 self.caster.normals, visible, lo, size, corners, self.W, abs_rays, abs_finder,
                                 edge_points, edge_random_eyes, self.eps, flat)
            return self._cast(O, D, self._eyes(O, D, L), m)

        return self._merge(self.caster.map(job, tasks), "adaptive", t0)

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
        self.state.hits = self.caster.hit_counts()
        return self.state


# ---------------------------------------------------------------------------------------------
# validation


def validate(caster, masks, windows, eyes_local, stride=1, progress=None):
    """Missing pixels per view for every mask in ``masks`` (list of (n_model,) bool).

    Each view is one eye through one window at its pixel resolution (pixel centres on a grid
    of ``stride``, counts scaled by stride²). A pixel is missing where the full model's
    first front hit is a face the mask removed (the culled faces are a subset of the full
    model's, so the culled render differs exactly there).

    Returns a dict of arrays: ``missing`` (n_masks, n_views) float64 [px], ``covered``
    (n_views,) [px of model], ``window`` (n_views,) int, ``eye`` (n_views,) int.
    """
    W = rk.window_table(windows)
    tasks = [(e, wi) for e in range(len(eyes_local)) for wi in range(len(windows))]
    stack = np.ascontiguousarray(np.stack(masks))  # (n_masks, n_model)
    eps = 1e-6 * caster.extent

    def job(task):
        e, wi = task
        eye = np.asarray(eyes_local[e], np.float64)
        w = windows[wi]
        if float((w.origin - eye) @ w.normal) >= -1e-9 * caster.extent:
            return None  # eye in (or behind) the window's plane: no view
        n = view_pixels(w, stride)
        R = np.empty((n, rk.ROW), np.float32)
        rk.pixel_rays(W, wi, w.pixels[0], w.pixels[1], stride, 0, n, eye, eps, R.reshape(-1))
        O, D = R[:, 0:3], R[:, 4:7]
        missing = np.zeros(len(stack), np.int64)
        back = np.empty(n, np.int64)
        covered = 0
        n_cast = n
        prim = caster.scene.run(O, D)
        for r in range(9):
            c, nb_ = rk.view_counts(prim, D, caster.facing, caster.normals32, caster.n_model, stack, missing,
                                    back)
            covered += c
            if nb_ == 0 or r == 8:
                break
            idx = back[:nb_].copy()
            O, D = caster._continue(O, D, prim, idx)
            prim = caster.scene.run(O, D)
            n_cast += nb_
        return missing, covered, n_cast

    missing, covered, window, eye_of = [], [], [], []
    chunk = max(1, 8 * caster.threads)
    for s in range(0, len(tasks), chunk):
        part = tasks[s:s + chunk]
        for (e, wi), r in zip(part, list(caster.map(job, part))):
            if r is None:
                continue
            caster.rays_cast += r[2]
            missing.append(r[0] * stride * stride)
            covered.append(r[1] * stride * stride)
            window.append(wi)
            eye_of.append(e)
        if progress:
            progress(len(part))
    return {"missing": np.array(missing, np.float64).T.reshape(len(masks), -1),
            "covered": np.array(covered, np.float64), "window": np.array(window, np.int64),
            "eye": np.array(eye_of, np.int64)}


def validation_eyes(box, n, seed=0):
    """(n, 3) float64: the validation's eye points, uniform in ``box``, from a random
    stream independent of every stream the sampler draws from."""
    rng = np.random.default_rng([int(seed), 0x5EED, 0xF00D])
    return np.asarray(box.min) + rng.random((n, 3)) * np.asarray(box.size)


def summarise_validation(result, k, windows, eyes_world, stride):
    """The report's validation figures for mask ``k`` of :func:`validate`'s result."""
    miss = result["missing"][k]
    if not len(miss):
        return {"views": 0}
    pixels = np.array([windows[w].pixels[0] * windows[w].pixels[1] for w in result["window"]], np.float64)
    worst = int(np.argmax(miss))
    return {
        "views": len(miss),
        "eyes": len(np.unique(result["eye"])),
        "pixel_stride": int(stride),
        "mean_missing_px": float(miss.mean()),
        "max_missing_px": float(miss.max()),
        "mean_missing_share": float((miss / pixels).mean()),
        "max_missing_share": float((miss / pixels).max()),
        "views_with_missing": int((miss > 0).sum()),
        "mean_model_px": float(result["covered"].mean()),
        "worst_view": {"eye_m": [float(x) for x in eyes_world[result["eye"][worst]]],
                       "window": windows[result["window"][worst]].name, "missing_px": float(miss[worst])},
    }


# ---------------------------------------------------------------------------------------------
# the whole stage


@dataclass
class CullResult:
    kept: np.ndarray  # (n_faces,) bool
    removed_by: np.ndarray  # (n_faces,) int8: -1 kept, else index into PASSES
    hits: np.ndarray  # (n_faces,) int64
    ring_added: np.ndarray  # (n_faces,) bool
    report: dict
    validation: dict | None = None


def cull(mesh, box, windows, occluders=(), double_sided=False, random_rays=RANDOM_RAYS, min_new=None, ring_k=1,
         seed=0, validate_views=0, validate_stride=1, max_phases=64, threads=None, progress=None,
         curve=False, record=None):
    """Cull ``mesh`` (a Mesh) for eyes in ``box`` (RoomBox) looking through ``windows``.

    Parameters
    ----------
    occluders : meshes that block rays but are neither culled nor output
    double_sided : count faces seen from either side (no back-face pass)
    random_rays : rays of the random phase
    min_new : stop when an adaptive phase finds fewer new faces (default 1: when one finds
        nothing new)
    ring_k : vertex-adjacent rings kept around the faces found
    validate_views : random eye points (independent of the sampler's) for the error measure
    curve : also validate the result as it stood after each phase (rays vs missing pixels)
    record : a list to receive every sampling batch as (origins, directions) float32 in the
        local frame (benchmarks re-cast them with raw Embree)

    Returns
    -------
    CullResult
    """
    from .room import RoomBox, shaft

    t_start = time.perf_counter()
    timings = {}
    n = mesh.n_faces
    shift = np.asarray(box.center, np.float64)
    V = mesh.vertices - shift
    F = mesh.faces
    box_l = RoomBox(np.asarray(box.min, np.float64) - shift, np.asarray(box.max, np.float64) - shift)
    frames = [window_in_frame(w, shift) for w in windows]
    eps = scale_epsilon(box_l, V)

    removed_by = np.full(n, -1, np.int8)
    t0 = time.perf_counter()
    if not double_sided:
        back = backfacing(V, F, box_l, eps)
        removed_by[back] = 0
    timings["backface"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    shafts = [shaft(box_l, f) for f in frames]
    out = outside_shafts(V, F, shafts, eps) & (removed_by < 0)
    removed_by[out] = 1
    timings["shaft"] = time.perf_counter() - t0
    candidates = removed_by < 0
    if progress:
        progress(1)

    # the ray scene: the whole mesh (faces removed by the exact passes still block rays:
    # hits on them from behind pass through) and the occluders
    t0 = time.perf_counter()
    parts_V = [V] + [o.vertices - shift for o in occluders]
    offsets = np.cumsum([0] + [len(p) for p in parts_V[:-1]])
    all_V = np.concatenate(parts_V)
    all_F = np.concatenate([F] + [o.faces + off for o, off in zip(occluders, offsets[1:])])
    extent = float(np.max(np.ptp(np.concatenate([all_V, box_l.corners()]), axis=0)))
    caster = VisibilityCaster(all_V, all_F, n, extent, double_sided, threads, box=box_l)
    _, Fw, _ = weld_arrays(V, F)
    neighbours = face_neighbours(Fw)
    timings["setup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    try:
        sampler = VisibilitySampler(caster, box_l, frames, V, F, neighbours, seed, record)
        if min_new is None:
            min_new = 1
        state = sampler.run(random_rays, min_new, max_phases, progress=progress)
        timings["sampling"] = time.perf_counter() - t0
        sampling_rays = caster.rays_cast
        embree_s = caster.embree_seconds()
        found = state.visible & candidates
        if (state.visible & ~candidates).any():  # cannot happen for an exact pass: say so
            raise AssertionError(f"{int((state.visible & ~candidates).sum())} faces hit by rays were removed by "
                                 "an exact pass")
        kept = ring(Fw, found, ring_k, allowed=candidates)
        ring_added = kept & ~found
        removed_by[candidates & ~kept] = 2

        report = {
            "stage": "cull",
            "input_triangles": int(n),
            "output_triangles": int(kept.sum()),
            "removed_fraction": float(1 - kept.sum() / max(n, 1)),
            "double_sided": bool(double_sided),
            "epsilon_m": eps,
            "passes": [],
            "ring": {"k": int(ring_k), "added": int(ring_added.sum())},
            "sampling": {
                "seed": int(seed), "random_rays": int(random_rays), "min_new_faces": int(min_new),
                "rays": int(sampling_rays), "rays_through_back_faces": int(caster.continued),
                "seconds": round(timings["sampling"], 3),
                "rays_per_second": float(sampling_rays / max(timings["sampling"], 1e-9)),
                "threads": caster.threads,
                # Embree's share of the workers' time; the rest is building rays, counting hits
                # and phase bookkeeping (and a thread waiting for the other at a phase's end)
                "embree_thread_seconds": round(embree_s, 3),
                "embree_share": float(embree_s / max(caster.threads * timings["sampling"], 1e-9)),
                "phases": state.history,
                "faces_found": int(found.sum()),
            },
        }
        left = n
        for k, name in enumerate(PASSES):
            r = int((removed_by == k).sum())
            report["passes"].append({"pass": name, "faces_in": left, "removed": r, "faces_out": left - r,
                                     "seconds": round(timings.get(name, timings["sampling"]), 3)})
            left -= r
        validation = None
        if validate_views:
            t0 = time.perf_counter()
            eyes = validation_eyes(box_l, validate_views, seed)
            masks = [kept]
            if curve:
                masks += _phase_masks(state, Fw, ring_k, candidates)
            res = validate(caster, masks, frames, eyes, validate_stride)
            validation = res
            eyes_world = eyes + shift
            report["validation"] = summarise_validation(res, 0, frames, eyes_world, validate_stride)
            report["validation"]["seconds"] = round(time.perf_counter() - t0, 3)
            if curve:
                cum = np.cumsum([h["rays"] for h in state.history])
                report["error_curve"] = []
                for k in range(1, len(masks)):
                    s = summarise_validation(res, k, frames, eyes_world, validate_stride)
                    report["error_curve"].append({"after_phase": k - 1, "rays": int(cum[k - 1]),
                                                  "kept_faces": int(masks[k].sum()),
                                                  "mean_missing_px": s["mean_missing_px"],
                                                  "max_missing_px": s["max_missing_px"]})
    finally:
        caster.close()
    report["seconds"] = round(time.perf_counter() - t_start, 3)
    return CullResult(kept, removed_by, state.hits, ring_added, report, validation)


def _phase_masks(state, Fw, ring_k, candidates):
    """The kept set as it stood after each sampling phase (for the error curve)."""
    masks = []
    for k in range(len(state.history)):
        found = (state.phase >= 0) & (state.phase <= k) & candidates
        masks.append(ring(Fw, found, ring_k, allowed=candidates))
    return masks
