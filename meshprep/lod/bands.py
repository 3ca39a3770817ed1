"""``lod``: distance-banded static level of detail around the room (seed system's
"multiresolution": geometry simplified to what the windows can show).

The faces are banded by their nearest corner's distance to the room box (limits doubling from
``first_band``); each band is simplified with meshoptimizer to an absolute geometric error
of ``pixel_error`` window pixels seen from the room point nearest to the band, with its
border locked, so seams between bands (and the input's own boundaries) stay exactly as they
were: no cracks. Albedo and normals weigh in the error (``simplify_with_attributes``).
Meshoptimizer only removes vertices, so kept vertices keep their position and attributes.

A band is cut into spatial tiles (:data:`TILE_FACES` faces at most), simplified with their
borders locked, and the faces near the tile borders are simplified again in a second pass.
Meshoptimizer's error is an area-weighted quadric, not a bound on the distance; the enforced
lod (:mod:`meshprep.lod.stream`, the only one: a mesh in memory is a store of one chunk,
:func:`meshprep.lod.model.lod`) measures each tile's two-sided distance to its own input at
certified points (:class:`~meshprep.core.certified.CertifiedDistance`), locks the input
vertices next to every point beyond the bound and simplifies the tile again, until all fit
(:func:`enforce_piece`, here); its tiles run at the same time on the schedulers here
(:func:`_tiles_at_once`: :func:`here`, :func:`tile_processes` or a cluster's tasks) and its
seam pieces are joined by :func:`take_back`. This module holds the pieces it is made of: the
bands and the pixel angle, the tiles, meshoptimizer on a piece, the enforcement of a piece,
the schedulers; and the raw path (:func:`simplify_bands`, not enforced: ``--no-enforce`` and
``--budget``), its tiles simplified on threads (:class:`BandSimplifier`; meshoptimizer runs
outside the lock).
"""

import time

import numpy as np

from meshprep.core.colour import DEFAULT_ALBEDO
from meshprep.core.mesh import Mesh
from meshprep.core.normals import vertex_normals
from meshprep.infra.executors import InProcess, Processes, Threads


def room_distance(points, box):
    """(n,) float64 [m]: Euclidean distance from ``points`` (n, 3) to the room box (0 inside)."""
    p = np.asarray(points, np.float64)
    a = np.subtract(np.asarray(box.min, np.float64), p)
    b = np.subtract(p, np.asarray(box.max, np.float64))
    np.maximum(a, b, out=a)
    np.maximum(a, 0.0, out=a)
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def face_room_distance(mesh, box):
    """(n_faces,) float64 [m]: distance from the room box to each face's nearest corner
    (a lower bound of the face's distance, so a face is banded where its error budget is
    the smaller)."""
    dv = room_distance(mesh.vertices, box)
    F = mesh.faces
    return np.minimum(np.minimum(dv[F[:, 0]], dv[F[:, 1]]), dv[F[:, 2]])


def pixel_angle(box, windows):
    """float [rad]: the smallest angle one window pixel subtends from any eye in the box.

    A pixel of pitch p at distance D subtends about p / D; D is at most the distance from
    the farthest box corner to the farthest window corner, so this angle is a lower bound.
    """
    angles = []
    for w in windows:
        pitch = min(w.width / w.pixels[0], w.height / w.pixels[1])
        far = max(float(np.linalg.norm(c - e)) for c in w.corners() for e in box.corners())
        angles.append(pitch / far)
    return min(angles)


def band_limits(max_distance, first_band=10.0, ratio=2.0):
    """(n_bands + 1,) float64 [m]: 0, first, first*ratio, ... up to past ``max_distance``."""
    limits = [0.0, first_band]
    for _ in range(64):
        if limits[-1] > max_distance:
            break
        limits.append(limits[-1] * ratio)
    limits[-1] = np.inf
    return np.array(limits)


#: a band is cut into spatial tiles of at most this many faces, simplified in parallel (the
#: medium scene, two workers: 50,000 gave 590,764 triangles against 608,916 with 100,000, in
#: the same time: a seam piece holds as many output faces as a tile's input became, and
#: smaller pieces lock less around a sample beyond the bound)
TILE_FACES = 50_000
#: vertex rings of faces around the tile borders that the second pass simplifies again
SEAM_RINGS = 3
#: texture coordinates weigh in the simplification: a shift of this many texels of the
#: largest atlas costs as much as the band's geometric budget (vertices on UV seams are
#: duplicated at one position; meshoptimizer keeps the two sides of a seam together)
UV_TEXELS = 2.0
#: enforcement rounds at most: each locks the input vertices next to samples beyond the bound
MAX_ROUNDS = 32
#: after every sample fits, prove the bound between samples too (the measure's ``prove``;
#: :class:`~meshprep.core.certified.CertifiedDistance` proves as it measures)
PROVE = True


def simplify_piece(faces, positions, attrs, weights, target_error, lock):
    """One piece of a band through meshoptimizer (its faces index its own vertices:
    ``positions`` float32, ``attrs``, ``lock`` bool or None), its border locked; returns its
    faces. A task of its own: on a thread or a cluster's worker, the same faces."""
    import meshoptimizer

    from meshprep.lod.meshopt import simplify

    options = meshoptimizer.SIMPLIFY_ERROR_ABSOLUTE | meshoptimizer.SIMPLIFY_LOCK_BORDER
    out, _ = simplify(faces, positions, target_error, attrs, weights, lock, options)
    return out


def _on_threads(pool):
    """A runner of ``simplify_piece`` argument tuples on ``pool`` (an executor of
    :mod:`meshprep.infra.executors`; None: here), results in order."""

    def run(pieces):
        if pool is None or len(pieces) < 2:
            return [simplify_piece(*a) for a in pieces]
        return pool.map(lambda a: simplify_piece(*a), pieces)

    return run


def tiles(vertices, faces, max_faces=TILE_FACES):
    """Spatially compact tiles of at most ``max_faces`` faces: recursive median bisection of
    the face centroids along their longest axis. Returns a list of sorted face index arrays
    that partition ``faces`` (deterministic)."""
    if len(faces) <= max_faces:
        return [np.arange(len(faces))]
    centroids = vertices[faces].mean(axis=1)
    out, stack = [], [np.arange(len(faces))]
    for _ in range(4 * (len(faces) // max(max_faces, 1) + 1) + 1):  # bounded: each cut halves a tile
        if not stack:
            break
        idx = stack.pop()
        if len(idx) <= max_faces:
            out.append(np.sort(idx))
            continue
        c = centroids[idx]
        axis = int(np.argmax(np.ptp(c, axis=0)))
        k = len(idx) // 2
        order = np.argpartition(c[:, axis], k)
        stack += [idx[order[k:]], idx[order[:k]]]
    return out


def vertex_rings(faces, seeds, k, n_verts):
    """(n_verts,) bool: the vertices within ``k`` face rings of the ``seeds`` (bool mask)."""
    mask = seeds.copy()
    for _ in range(k):
        touched = mask[faces].any(axis=1)
        grown = mask.copy()
        grown[faces[touched].reshape(-1)] = True
        if (grown == mask).all():
            break
        mask = grown
    return mask


def non_manifold_vertices(faces, n_verts):
    """(n_verts,) bool: the vertices of edges that three faces or more share."""
    from meshprep.core.geometry import _edge_keys

    fixed = np.zeros(n_verts, bool)
    if not len(faces):
        return fixed
    keys, n = _edge_keys(np.asarray(faces, np.int64))
    uniq, counts = np.unique(keys, return_counts=True)
    many = uniq[counts > 2]
    fixed[many // n] = True
    fixed[many % n] = True
    return fixed


def seam_vertices(faces, pieces, n_verts):
    """(n_verts,) bool: the vertices that faces of two of ``pieces`` (face index arrays) share."""
    owner = np.full(n_verts, -1, np.int64)
    seam = np.zeros(n_verts, bool)
    for k, idx in enumerate(pieces):
        vs = np.unique(faces[idx])
        seam[vs[(owner[vs] >= 0) & (owner[vs] != k)]] = True
        owner[vs] = k
    return seam


class BandSimplifier:
    """Simplifies one band in spatial tiles on a thread pool (meshoptimizer runs outside
    Python's lock) or a cluster's workers (``run``), tile borders locked; then a second pass
    over the faces within :data:`SEAM_RINGS` rings of the tile borders, cut into tiles of their own, lets the
    borders simplify too with the seams' outer edges locked — no cracks, as between bands.
    The vertices of non-manifold edges (three faces or more) are locked too: a tile holding
    two of an edge's faces would see it as an inner edge and collapse it, and the third face,
    in another tile, would be left on a new border."""

    def __init__(self, V, V32, F, attrs, weights, error, run, max_faces=TILE_FACES, pieces=None):
        self.V, self.V32, self.F = V, V32, F
        self.attrs, self.weights, self.error = attrs, weights, error
        # simplify_piece argument tuples -> their faces, in order (_on_threads, a cluster's PieceTasks)
        self.run = _on_threads(None) if run is None else run
        self.max_faces = max_faces
        self.tiles = tiles(V, F, max_faces) if pieces is None else list(pieces)  # face index arrays
        self.seam = seam_vertices(F, self.tiles, len(V))  # vertices that faces of two tiles share
        self.fixed = non_manifold_vertices(F, len(V))
        self.simplified = 0  # pieces simplified, for the report

    def _simplify(self, pieces, lock):
        """Each of ``pieces`` (face arrays in the band's vertex indices) simplified on its own
        vertices only (the cost scales with the piece, not with the mesh); faces in the band's
        indices."""
        args, keeps = [], []
        for F in pieces:
            keep, local = np.unique(F, return_inverse=True)
            args.append((local.reshape(F.shape), self.V32[keep], self.attrs[keep], self.weights, self.error,
                         lock[keep]))
            keeps.append(keep)
        return [keep[G] for keep, G in zip(keeps, self.run(args))]

    def __call__(self, lock):
        lock = lock | self.fixed
        parts = self._simplify([self.F[idx] for idx in self.tiles], lock)
        self.simplified += len(parts)
        G = np.concatenate(parts) if parts else np.zeros((0, 3), np.int64)
        if len(self.tiles) < 2 or not len(G):
            return G
        near = vertex_rings(G, self.seam, SEAM_RINGS, len(self.V))
        zone = near[G].any(axis=1)
        Z = G[zone]
        pieces = [Z[idx] for idx in tiles(self.V, Z, self.max_faces)]
        self.simplified += len(pieces)
        return np.concatenate([G[~zone]] + self._simplify(pieces, lock))


def _enforce(simplifier, measure, n_verts, max_rounds=MAX_ROUNDS, prove=False):
    """Simplify, measure, lock the input vertices next to the samples beyond the bound,
    again, until every sample fits — and, with ``prove``, until the bound is also proven
    between the samples where they come within 70 % of it (``measure.prove``: the faces
    there cut into quarters, certificates, more exact samples; a triangle found beyond the
    bound locks the input vertices next to it); where a round finds nothing new to lock,
    the locks grow by rings around the offending vertices (one more ring each time), so the
    loop converges (a region locked whole is its input again). Returns (faces, figures)."""
    lock = np.zeros(n_verts, bool)
    asked = np.zeros(n_verts, np.int64)
    first = None
    level = 0
    t_measure = 0.0
    for rnd in range(max_rounds):
        G = simplifier(lock)
        if first is None:
            first = len(G)
        t = time.perf_counter()
        m = measure.measure(G)
        if m.violations == 0 and prove:  # every sample fits: prove it between them too
            m = measure.prove(G)
        t_measure += time.perf_counter() - t
        if m.violations == 0:
            break
        seeds = np.zeros(n_verts, bool)
        seeds[m.lock] = True
        new = seeds & ~lock
        # a vertex asked for again was locked and did not mend what is next to it: the ring
        # around it too, one ring wider each time it is asked for
        again = np.flatnonzero(seeds & lock)
        asked[again] += 1
        for k in np.unique(asked[again]).tolist():
            ring = np.zeros(n_verts, bool)
            ring[again[asked[again] == k]] = True
            new |= vertex_rings(measure.F, ring, k, n_verts) & ~lock
        if not new.any():
            level += 1
            new = vertex_rings(measure.F, seeds, level, n_verts) & ~lock
        lock |= new
    return G, {"triangles_at_target": int(first), "rounds": rnd + 1, "locked_vertices": int(lock.sum()),
               "bound_met": bool(m.violations == 0), "in_to_out_m": m.in_to_out, "out_to_in_m": m.out_to_in,
               "measure_seconds": round(t_measure, 3)}


class _InContext:
    """A piece's measure: the piece's output with the output around it (``context``, faces
    in the same vertices) against the input around it; only the piece's faces are measured
    to the input (:meth:`~meshprep.core.certified.CertifiedDistance.measure`'s ``check``).
    The piece's faces (``faces``) are what is simplified: an input vertex to lock that is
    not one of theirs (the tiles removed it) stands for the vertex of theirs fewest input
    edges away, and the locks' rings grow on their faces."""

    def __init__(self, distance, context, faces):
        from meshprep.core.certified import nearest_marked

        self.distance, self.context, self.F = distance, context, faces
        marked = np.zeros(len(distance.V), bool)
        marked[faces.reshape(-1)] = True
        self.anchor = nearest_marked(distance.adj_off, distance.adj, marked)

    def _mapped(self, m):
        m.lock = np.unique(self.anchor[m.lock])
        return m

    def measure(self, G):
        return self._mapped(self.distance.measure(np.concatenate([G, self.context]), check=len(G)))

    def prove(self, G):
        return self._mapped(self.distance.prove(np.concatenate([G, self.context]), check=len(G)))


def enforce_piece(VL, V32, F, attrs, weights, error, lock, inputs=None, context=None):
    """One piece of a band simplified with its border and ``lock`` locked, its bound enforced
    (:func:`_enforce`) — a task of its own, the same faces wherever it runs. A tile is
    measured against its own input (``inputs`` None: ``F``; its border is locked, so its output
    replaces exactly its input); a piece of the seam pass, made of simplified faces, against
    the input faces around it (``inputs``), the output faces around it (``context``) standing
    in for the rest of the band. Every index is into ``VL`` (float64), ``V32`` and
    ``attrs``: the piece's own vertices. Where no round meets the bound the piece stays as it
    was (``kept``: a tile is its input; a seam piece, its tiles' enforced faces).
    Returns (faces, figures)."""
    from meshprep.core.certified import CertifiedDistance

    measured = CertifiedDistance(VL, F if inputs is None else inputs, error)
    measure = measured if context is None else _InContext(measured, context, F)

    def simplifier(extra):
        return simplify_piece(F, V32, attrs, weights, error, lock | extra)

    G, figures = _enforce(simplifier, measure, len(VL), prove=PROVE)
    figures["proof"] = getattr(measured, "proof", None)
    figures["kept"] = not figures["bound_met"]
    if figures["kept"]:  # as it was: at no distance from what it was (the tiles' figures hold for a seam piece)
        G = F
        figures.update({"in_to_out_m": 0.0, "out_to_in_m": 0.0})
    figures.update({"certified_area_share": measured.certified_share() if not figures["kept"] else 1.0,
                    "input_area_m2": float(_area(VL, measured.F)), "samples": int(measured.samples),
                    "input_spacing_m": measured.spacing, "input_faces": int(len(measured.F))})
    return G, figures


def _area(V, F):
    T = V[F]
    return 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1).sum() if len(F) else 0.0


class LocalTiles:
    """:func:`enforce_piece` jobs (or, on worker processes, :class:`Task`) on an executor of
    this machine (:mod:`meshprep.infra.executors`), as :func:`_tiles_at_once` sends them (a
    cluster's :class:`meshprep.lod.tasks.PieceTasks` answers the same calls, with argument
    tuples only): :func:`here` one after the other, :func:`tile_processes` on worker processes."""

    def __init__(self, executor, slots):
        self.executor, self.slots = executor, slots
        self.takes_tasks = isinstance(executor, Processes)  # jobs made on the workers, from the spool

    @property
    def pool(self):
        return self.executor

    def submit_tile(self, job):
        if isinstance(job, Task):
            return self.executor.submit(job.fn, *job.args)
        return self.executor.submit(enforce_piece, *job)

    def tile_result(self, future):
        return future.result()

    def close(self):
        self.executor.close()


def here():
    """Enforced tiles in this process, one after the other (futures already done)."""
    return LocalTiles(InProcess(), 1)


def _overlaps(lo, hi, box_lo, box_hi):
    return ((lo <= box_hi) & (hi >= box_lo)).all(axis=1)


def take_back(parts, new, rest, check):
    """Join a seam pass: the faces off the seams (``rest``) and each piece's new faces;
    ``check(joined)`` measures where the pieces meet and returns which pieces lie next to a
    sample beyond the bound (None: none); those go back to their old faces (``parts``), and
    again, until every sample fits (every piece back is the tiles' result, which met the
    bound). ``check`` None: nothing to check. Returns (faces, each piece's faces, which went
    back, checks made)."""
    back = np.zeros(len(parts), bool)
    checks = 0
    while True:
        cur = [parts[k] if back[k] else new[k] for k in range(len(parts))]
        G = np.concatenate([rest] + cur)
        if check is None or back.all():
            break
        hit = check(G)
        checks += 1
        if hit is None:
            break
        revert = hit & ~back
        if not revert.any():  # cannot happen: every piece back is the tiles' result
            revert = ~back
        back |= revert
    return G, cur, back, checks


def band_figures(plan, results, seam=None):
    """An enforced band's figures from its tiles' and seam pieces': counts at the target (the
    tiles' and seam pieces' first rounds) and enforced, the locked vertices, the largest
    distances measured each way (over every tile and kept seam piece: an upper bound of the
    band's), the share of the input's area proven by the certificate."""
    figs = [f for _, f in results]
    at_target = sum(f["triangles_at_target"] for f in figs)
    if seam is not None:
        at_target += seam["faces_at_target"] - seam["faces_in"]
    every = figs + (seam["figures"] if seam else [])
    area = np.array([f["input_area_m2"] for f in figs])
    share = np.array([f["certified_area_share"] for f in figs])
    entry = {"tiles": len(plan["tiles"]), "triangles_at_target": int(at_target),
             "rounds": max(f["rounds"] for f in every), "locked_vertices": int(sum(f["locked_vertices"] for f in every)),
             "bound_met": True, "tiles_kept": int(sum(f["kept"] for f in figs)),
             "in_to_out_m": max(f["in_to_out_m"] for f in every), "out_to_in_m": max(f["out_to_in_m"] for f in every),
             "measure_seconds": round(sum(f["measure_seconds"] for f in every), 3),
             "certified_area_share": round(float((area * share).sum() / area.sum()) if area.sum() > 0 else 1.0, 6),
             "samples": int(sum(f["samples"] for f in every)),
             "input_spacing_m": float(np.median([f["input_spacing_m"] for f in figs])),
             "pieces_simplified": int(sum(f["rounds"] for f in every))}
    proofs = [f["proof"] for f in every if f.get("proof")]
    if proofs:
        entry["proof"] = {k: sum(p[k] for p in proofs) for k in ("input_faces_to_prove", "output_faces_to_prove",
                                                                  "triangles_tried", "unproven_input_area_m2",
                                                                  "unproven_output_area_m2")}
        entry["proof"]["unproven_input_area_share"] = round(
            entry["proof"]["unproven_input_area_m2"] / max(float(area.sum()), 1e-300), 6)
    if seam is not None:
        entry["seam_pass"] = {k: v for k, v in seam.items() if k != "figures"}
    return entry


def simplify_band(VL, V32, F, attrs, weights, error, measure=False, max_faces=TILE_FACES, run=None):
    """One band, not enforced: its vertices (float64 in the mesh's centred frame, and
    float32), its faces, the attributes and weights, its target error; returns (faces, the
    band's report figures). Its tiles are simplified by ``run`` (:class:`BandSimplifier`);
    with ``measure`` its two-sided distance to its input is measured, not enforced. A task of
    its own (a band's result depends on the band alone): in this process or another. The
    enforced lod is :func:`meshprep.lod.stream.lod_streamed`."""
    from meshprep.core.distance import BandDistance

    entry = {}
    t = time.perf_counter()
    if error > 0:
        simplifier = BandSimplifier(VL, V32, F, attrs, weights, error, run, max_faces)
        entry["tiles"] = len(simplifier.tiles)
        G = simplifier(np.zeros(len(VL), bool))
        entry["triangles_at_target"] = int(len(G))
        if measure:
            measured = BandDistance(VL, F, error)
            m = measured.measure(G)
            entry.update({"in_to_out_m": m.in_to_out, "out_to_in_m": m.out_to_in,
                          "bound_met": bool(m.violations == 0)})
            entry.update({"certified_area_share": round(measured.certified_share(), 6),
                          "samples": int(measured.samples), "input_spacing_m": measured.spacing,
                          "pieces_simplified": int(simplifier.simplified)})
    else:  # the first band is kept as it is (no error allowed)
        G = F
        entry.update({"triangles_at_target": int(len(F))})
        if measure:
            entry.update({"in_to_out_m": 0.0, "out_to_in_m": 0.0, "bound_met": True,
                          "certified_area_share": 1.0})
    entry.update({"triangles_out": int(len(G)), "seconds": round(time.perf_counter() - t, 3)})
    return G, entry


def _band_process(VL, V32, F, attrs, weights, error, measure, max_faces, threads):
    """:func:`simplify_band` in a worker process, its tiles on ``threads`` threads."""
    pool = Threads(threads) if threads > 1 else None
    try:
        return simplify_band(VL, V32, F, attrs, weights, error, measure, max_faces, _on_threads(pool))
    finally:
        if pool is not None:
            pool.close()


class Task:
    """A job that the worker makes itself: ``fn(*args)`` reads its piece (from files this
    machine's processes share, e.g. the streamed lod's spool), enforces it and returns what the
    band's ``done`` takes. Only :func:`tile_processes` takes one: the job is then built on the
    worker, at the same time as the others, not in the process that sends it."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args


def _one_thread():
    """A worker process of :func:`tile_processes` runs one thread (libigl's distance queries
    too): the pool already has a process a core, so ``threads`` workers are ``threads``
    cores. Set before libigl is first called in the process, which reads it once. On two
    cores it costs nothing (medium scene, streamed lod, two workers: 51.3 s and 47.5 s, the
    workers' CPU 75.4 s and 69.4 s, against 51.8 s and 49.4 s, 73.6 s and 70.3 s with
    libigl on both cores in each worker). Forced: the worker inherits the count given to the
    process that started the pool (:func:`~meshprep.core.rays.pin_library_threads`)."""
    from meshprep.core.rays import pin_library_threads

    pin_library_threads(1, force=True)


def tile_processes(n):
    """Enforced tiles (or :class:`Task`) on ``n`` spawned worker processes of one thread each
    (:func:`_one_thread`), two tiles waiting a worker."""
    return LocalTiles(Processes(n, initializer=_one_thread), 2 * n)


def _tiles_at_once(work, runner):
    """Every enforced band's tiles at the same time on ``runner`` (:func:`tile_processes`: worker
    processes, as a tile's measure is Python and libigl calls that hold the interpreter's lock,
    so threads could not share it; or a cluster's tasks), the largest bands' first, at most
    ``runner.slots`` tiles waiting. ``work``: (band, a function returning the band's object,
    a :class:`meshprep.lod.stream.StreamedBand`, whose jobs are read from the chunks as they
    are sent). A band's object is made and its tiles cut when the last
    band's are all sent, and a job is made when a slot is free, so the tiles in memory are a
    few, not every band's. A band whose tiles are done has its seam pieces sent before any
    other tile, and joined here. Returns {band: (its object, (faces, figures))}: the same faces on
    every runner."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending = list(work)
    state, inflight, out = {}, {}, {}
    queue = []  # [band, iterator of (index, job)] not yet sent, the next first

    def advance(b):
        """The band's tiles or seam pieces are all done: its seams next, or its result."""
        st = state[b]
        band = st["band"]
        while not st["left"]:
            if st["phase"] == "tiles":
                n, jobs = band.seams(st["results"])
                st.update(phase="seams", results=[None] * n, left=n)
                if n:
                    queue.insert(0, [b, enumerate(jobs)])
                    return
                st["results"] = None
            G, figures = band.finish(st["results"])
            figures.update({"triangles_out": int(len(G)), "seconds": round(time.perf_counter() - st["t"], 3)})
            out[b] = (band, (G, figures))
            del state[b]
            return

    while pending or queue or inflight:
        while len(inflight) < runner.slots and (queue or pending):
            if not queue:
                b, make = pending.pop(0)
                band = make()
                n, jobs = band.tiles()
                state[b] = {"band": band, "phase": "tiles", "results": [None] * n, "left": n,
                            "t": time.perf_counter()}
                queue.append([b, enumerate(jobs)])
                advance(b)
                continue
            b, jobs = queue[0]
            nxt = next(jobs, None)
            if nxt is None:
                queue.pop(0)
                continue
            k, job = nxt
            inflight[runner.submit_tile(job)] = (b, k)
        if not inflight:
            continue
        finished, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
        for fut in finished:
            b, k = inflight.pop(fut)
            st = state[b]
            st["results"][k] = st["band"].done(k, runner.tile_result(fut))
            st["left"] -= 1
            advance(b)
    return out


def simplify_bands(mesh, box, windows, pixel_error=1.0, first_band=10.0, normals=None, measure=False,
                   threads=None, max_faces=TILE_FACES, runner=None, processes=True):
    """Simplify every band of ``mesh`` with meshoptimizer alone (not enforced: the raw path
    under ``--no-enforce`` and ``--budget``); returns ``(faces, band_of_face, bands,
    face_band, theta)``.

    ``faces`` (n_out, 3) int64 index ``mesh.vertices``; ``bands`` is a list of dicts with
    the band's distance range, target error, triangle counts and, with ``measure``, its
    measured two-sided distance (:class:`~meshprep.core.distance.BandDistance`), not
    enforced. ``runner``: what simplifies the tiles (a list of :func:`simplify_piece`
    argument tuples -> their faces), e.g. a cluster's :class:`meshprep.lod.tasks.PieceTasks`
    (the same faces), which also takes measured bands (``submit_band``: a task a band);
    default this process's threads. Measured bands run at the same time in ``threads``
    worker processes (``processes``), a band a process. The same faces in every case.
    """
    from meshprep.core.rays import resolve_threads

    theta = pixel_angle(box, windows)
    V = mesh.vertices
    dist = face_room_distance(mesh, box)
    limits = band_limits(float(dist.max()) if len(dist) else 0.0, first_band)
    face_band = np.searchsorted(limits, dist, side="right") - 1
    if normals is None:
        normals = vertex_normals(mesh.vertices, mesh.faces)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0)) if len(V) else np.zeros(3)
    VL = V - centre  # float64 in a frame at the mesh's centre: the measure's
    V32 = np.ascontiguousarray(VL, dtype=np.float32)  # float32 near the origin: 10^6 m safe
    albedo = mesh.albedo if mesh.albedo is not None else np.full((mesh.n_verts, 3), DEFAULT_ALBEDO, np.float32)
    uv = mesh.uv if mesh.textured else np.zeros((mesh.n_verts, 0), np.float32)
    attrs = np.ascontiguousarray(np.hstack([albedo, normals, uv]).astype(np.float32))
    # a texture coordinate shift of UV_TEXELS texels of the largest atlas weighs as much as the budget
    uv_step = UV_TEXELS / max((max(t.size) for t in mesh.textures), default=1) if mesh.textured else 1.0
    threads = resolve_threads(threads)
    pool = Threads(threads) if threads > 1 and runner is None else None
    run = _on_threads(pool) if runner is None else runner
    out, out_band, bands, jobs = [], [], [], []
    procs = None

    def band_args(F, weights, error):
        keep, local = np.unique(F, return_inverse=True)  # the band on its own vertices
        return keep, (VL[keep], V32[keep], local.reshape(F.shape), attrs[keep], weights, float(error))

    try:
        for b in range(len(limits) - 1):
            sel = face_band == b
            if not sel.any():
                continue
            F = mesh.faces[sel]
            error = pixel_error * theta * limits[b]
            # attribute weights: an albedo step of 0.05 or a normal turn of 0.25 rad costs as much
            # as the band's geometric budget
            weights = np.array([error / 0.05] * 3 + [error / 0.25] * 3 + [error / uv_step] * uv.shape[1], np.float32)
            entry = {"band": b, "distance_m": [float(limits[b]), float(limits[b + 1])],
                     "target_error_m": float(error), "triangles_in": int(len(F))}
            jobs.append((b, F, entry, weights, error))
        # the bands: one after the other here (their tiles on the threads or the runner), or,
        # where they are measured, at the same time in worker processes, the largest first (a
        # band's measure is mostly single-threaded Python and libigl calls that hold the
        # interpreter's lock: threads cannot share it); the same faces either way
        work = sorted([j for j in jobs if j[4] > 0], key=lambda j: -len(j[1]))
        futs = {}
        many = measure and len(work) > 1
        if many and runner is not None and hasattr(runner, "submit_band"):  # a task a band
            for b, F, _, weights, error in work:
                keep, args = band_args(F, weights, error)
                futs[b] = (keep, runner.submit_band(args, measure, max_faces))
        elif many and threads > 1 and runner is None and processes:
            procs = Processes(min(threads, len(work)))
            for b, F, _, weights, error in work:
                keep, args = band_args(F, weights, error)
                futs[b] = (keep, procs.submit(_band_process, *args, measure, max_faces, threads))
        for b, F, entry, weights, error in jobs:
            if b in futs:
                keep, fut = futs.pop(b)
                G, figures = fut.result()
            else:
                keep, args = band_args(F, weights, error)
                G, figures = simplify_band(*args, measure, max_faces, run)
            entry.update(figures)
            G = keep[G]
            out.append(G)
            out_band.append(np.full(len(G), b))
            bands.append(entry)
    finally:
        if pool is not None:
            pool.close()
        if procs is not None:
            procs.close()
    faces = np.concatenate(out) if out else np.zeros((0, 3), np.int64)
    return faces, np.concatenate(out_band) if out_band else np.zeros(0, int), bands, face_band, theta


def _compact(vertices, faces):
    """A Mesh of ``faces`` holding only the vertices they use."""
    return Mesh(vertices, faces).submesh(np.ones(len(faces), bool))[0]


def hausdorff_in_pixels(bands, theta):
    """Add each measured band's two-sided distance [m] and, in window pixels at the band's
    floor (``theta`` the pixel angle), ``hausdorff_px`` to its report entry."""
    for entry in bands:
        if "in_to_out_m" in entry:
            h = max(entry["in_to_out_m"], entry["out_to_in_m"])
            px = theta * entry["distance_m"][0]
            entry.update({"hausdorff_m": float(h),
                          "hausdorff_px": float(h / px) if px > 0 else (0.0 if h == 0 else None)})


def new_boundary_edges(mesh_in, mesh_out, decimals=9):
    """(n, 2, 3) float64: boundary edges of ``mesh_out`` that are not boundary edges of
    ``mesh_in``, compared by vertex positions (rounded to ``decimals``). Empty = crack-free.
    Vertices at one position are one vertex here: the two sides of a UV seam are joined."""
    from meshprep.core.geometry import boundary_edges
    from meshprep.core.mesh import weld_arrays

    def canon(mesh):
        V, F, _ = weld_arrays(mesh.vertices, mesh.faces)
        P = np.round(V[boundary_edges(F)], decimals)  # (n, 2, 3)
        d = P[:, 0] - P[:, 1]
        first = np.argmax(d != 0, axis=1)
        a_first = d[np.arange(len(d)), first] <= 0  # a <= b lexicographically
        lo = np.where(a_first[:, None], P[:, 0], P[:, 1])
        hi = np.where(a_first[:, None], P[:, 1], P[:, 0])
        return P, np.concatenate([lo, hi], axis=1)

    _, key_in = canon(mesh_in)
    P_out, key_out = canon(mesh_out)
    known = {tuple(r) for r in key_in.tolist()}
    extra = [i for i, r in enumerate(key_out.tolist()) if tuple(r) not in known]
    return P_out[extra]
