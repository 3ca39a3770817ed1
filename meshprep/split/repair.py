"""``split``: repair CAD filler geometry (seed system, section "model preparation").

1. weld exactly coincident vertices, drop duplicated faces;
2. subdivide until every edge is <= ``max_edge``: red-green refinement, each marked edge
   (longer than ``max_edge``) split at its midpoint in every face that uses it, so no
   T-junction appears; vertices never move, so the surface is unchanged;
3. drop faces lying on the scanned surface (every corner and the centroid within ``tol``)
   or buried inside it (rays to the sky and the horizon meet the scan from behind);
4. find intersecting pairs of non-adjacent faces (k-d tree broad phase on centroids, exact
   triangle-triangle narrow phase) and remove a minimal-area cover of them (greedy), then
   check again that none is left.
"""

import time
from dataclasses import dataclass

import numpy as np

from meshprep.core.geometry import (
    min_angles_deg,
    split_edges,
    triangles_intersect,
    unique_edges,
)
from meshprep.core.mesh import Mesh, weld
from meshprep.core.rays import EmbreeRays, resolve_threads
from meshprep.core.tolerance import BROAD_PHASE

MAX_ITERATIONS = 64


def duplicate_faces(F):
    """(n_faces,) bool: faces whose vertex set repeats an earlier face's (either winding)."""
    key = np.sort(F, axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    dup = np.ones(len(F), bool)
    dup[first] = False
    return dup


def subdivide(mesh, max_edge):
    """Split faces until every edge is <= ``max_edge`` [m], conformingly.

    Returns ``(mesh, face_src, iterations)``; ``face_src`` maps new faces to input faces.
    Input vertices keep their indices; new vertices (edge midpoints) follow, with albedo
    interpolated.
    """
    if not max_edge > 0:
        raise ValueError(f"max_edge must be > 0 [m], got {max_edge}")
    V, F = mesh.vertices.copy(), mesh.faces.copy()
    A = None if mesh.albedo is None else mesh.albedo.astype(np.float64)
    src = np.arange(len(F))
    for it in range(MAX_ITERATIONS):
        E, fe = unique_edges(F)
        L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
        marked = L > max_edge
        if not marked.any():
            return Mesh(V, F, None if A is None else A.astype(np.float32), mesh.name), src, it
        F_next, parent = split_edges(V, F, E, fe, marked)
        V = np.vstack([V, 0.5 * (V[E[marked, 0]] + V[E[marked, 1]])])
        if A is not None:
            A = np.vstack([A, 0.5 * (A[E[marked, 0]] + A[E[marked, 1]])])
        F, src = F_next, src[parent]
    raise RuntimeError(f"subdivision did not reach max_edge={max_edge} in {MAX_ITERATIONS} iterations")


def intersecting_pairs(V, F, chunk=200_000):
    """(n_pairs, 2) int64: pairs of faces (i < j) sharing no edge whose triangles intersect.

    Broad phase: centroids within the sum of the two triangles' circumscribing radii
    (k-d tree), then bounding boxes; narrow phase :func:`~meshprep.core.geometry.triangles_intersect`.
    """
    from scipy.spatial import cKDTree

    if len(F) < 2:
        return np.zeros((0, 2), np.int64)
    tri = V[F]
    c = tri.mean(axis=1)
    radius = np.linalg.norm(tri - c[:, None], axis=2).max(axis=1)
    tree = cKDTree(c)
    pairs = tree.query_pairs(2 * float(radius.max()) * (1 + BROAD_PHASE), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64)
    d = np.linalg.norm(c[pairs[:, 0]] - c[pairs[:, 1]], axis=1)
    pairs = pairs[d <= (radius[pairs[:, 0]] + radius[pairs[:, 1]]) * (1 + BROAD_PHASE)]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    pairs = pairs[np.all((lo[pairs[:, 0]] <= hi[pairs[:, 1]]) & (lo[pairs[:, 1]] <= hi[pairs[:, 0]]), axis=1)]
    # adjacent faces (sharing two vertices) are not tested
    shared = (F[pairs[:, 0], :, None] == F[pairs[:, 1], None, :]).sum(axis=(1, 2))
    pairs = pairs[shared < 2]
    hits = []
    for s in range(0, len(pairs), chunk):
        p = pairs[s:s + chunk]
        hits.append(p[triangles_intersect(tri[p[:, 0]], tri[p[:, 1]])])
    return np.concatenate(hits).astype(np.int64)


def cover_pairs(pairs, area):
    """Faces to remove so that no pair is left: greedy, most pairs first, then least area.

    Returns (n_removed,) int64 face indices.
    """
    import heapq

    if len(pairs) == 0:
        return np.zeros(0, np.int64)
    partners = {}
    for a, b in pairs.tolist():
        partners.setdefault(a, set()).add(b)
        partners.setdefault(b, set()).add(a)
    heap = [(-len(p), area[f], f) for f, p in partners.items()]
    heapq.heapify(heap)
    removed = []
    for _ in range(len(heap) * 4 + 1):
        if not heap:
            break
        neg, _, f = heapq.heappop(heap)
        live = partners.get(f)
        if not live:
            continue
        if -neg != len(live):  # stale entry: push back with its current degree
            heapq.heappush(heap, (-len(live), area[f], f))
            continue
        removed.append(f)
        for g in live:
            partners[g].discard(f)
            if partners[g]:
                heapq.heappush(heap, (-len(partners[g]), area[g], g))
        partners[f] = set()
    return np.array(sorted(removed), np.int64)


class ScanSurface:
    """The scanned surface for redundancy tests: exact distances to it (libigl's AABB tree,
    :class:`~meshprep.core.distance.SurfaceIndex`, every core) and ray parity (Embree, through
    :class:`~meshprep.core.rays.EmbreeRays` on ``threads`` threads), each built once, when first
    needed."""

    def __init__(self, mesh, threads=None):
        self.mesh = mesh
        self.threads = resolve_threads(threads)
        self._rays = None
        self._index = None

    def distance(self, points):
        """(n,) float64 [m]: the exact distance from each point to the scan."""
        from meshprep.core.distance import SurfaceIndex

        if self._index is None:
            centre = self.mesh.bounds().mean(axis=0)  # libigl in float64 near the origin
            self._centre = centre
            self._index = SurfaceIndex(self.mesh.vertices - centre, self.mesh.faces)
        return self._index.nearest(np.asarray(points, float) - self._centre)[0]

    def first_hits(self, origins, direction):
        """For rays from ``origins`` (n, 3) along unit ``direction`` (3,): (hit (n,) bool,
        back (n,) bool) — whether the first surface hit is seen from behind (its outward
        normal points along the ray), i.e. the ray starts inside the scanned solid."""
        if self._rays is None:
            self._rays = EmbreeRays([self.mesh], self.threads)
            t = self.mesh.triangles()
            self._normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        origins = np.asarray(origins, float)
        res = self._rays.first_hits(origins, np.broadcast_to(np.asarray(direction, np.float32), origins.shape))
        hit = res["hit"]
        back = np.zeros(len(origins), bool)
        back[hit] = self._normals[res["prim"][hit]] @ np.asarray(direction, float) > 0
        return hit, back

    def close(self):
        """Stop the ray caster's worker threads."""
        if self._rays is not None:
            self._rays.close()

    def query(self, points, within, origins, directions):
        """What :func:`redundant_faces` asks of a scan, in one call: the distances of
        ``points`` (n, 3) — exact wherever they are at most ``within`` [m] — and the first
        hits of rays from ``origins`` (m, 3) along each of ``directions`` (k, 3), unit:
        ``(distance (n,), hit (k, m), back (k, m))``."""
        dist = self.distance(points)
        hit = np.zeros((len(directions), len(origins)), bool)
        back = np.zeros_like(hit)
        for j, d in enumerate(directions):
            hit[j], back[j] = self.first_hits(origins, d)
        return dist, hit, back


#: faces of the scan :class:`ChunkedScan` holds at once (whole chunks): a group's distance
#: index and ray scene take some hundreds of MB at this size
GROUP_FACES = 2_000_000


class ChunkedScan:
    """The scan as its chunks, never joined: ``chunks`` a sequence of Mesh, each read when it
    is asked for (the manifest's chunk files:
    :class:`~meshprep.pipelines.artefacts.MeshFiles`). The chunks are read once to measure
    them (faces, box, the resolution's edges), then once more for :meth:`query`, in groups of
    consecutive chunks of about ``group_faces`` faces, each group's distance index and ray
    scene built, used and let go in turn, so memory follows a group, not the scan.

    The answers are :class:`ScanSurface`'s over the joined chunks: both work in the joined
    scan's frame (the centre of its box), so the float32 ray scenes and the float64 distance
    queries hold the same numbers. A point is measured against the groups whose box, grown
    by ``within``, holds it: the least of these distances is the exact one wherever that is
    at most ``within`` (the nearest face then lies in such a group), and more than
    ``within`` elsewhere (inf where no group is that near). A ray is cast against the groups
    whose box it crosses and its nearest hit is kept (on a tie, the group read first)."""

    def __init__(self, chunks, threads=None, group_faces=GROUP_FACES):
        self.chunks = chunks
        self.threads = resolve_threads(threads)
        self.group_faces = int(group_faces)
        lengths, boxes, faces, every = [], [], [], []
        for m in chunks:  # the survey: one chunk at a time
            if not m.n_faces:
                boxes.append(None)
                faces.append(0)
                continue
            tri = m.triangles()
            lengths.append(np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1))
            boxes.append(m.bounds())
            every.append((m.vertices.min(axis=0), m.vertices.max(axis=0)))
            faces.append(m.n_faces)
        if not lengths:
            from meshprep.infra.errors import InputError

            raise InputError("the scan has no faces: give the scanned chunks (--scan or the manifest's model.chunks)")
        self._median = float(np.median(np.concatenate(lengths)))
        del lengths
        lo = np.min([b[0] for b in boxes if b is not None], axis=0)
        hi = np.max([b[1] for b in boxes if b is not None], axis=0)
        # the joined scan's frames: its used vertices' box for the distances (ScanSurface),
        # every vertex's for the rays (EmbreeRays)
        self.centre = np.array([lo, hi]).mean(axis=0)
        self.ray_origin = 0.5 * (np.min([e[0] for e in every], axis=0) + np.max([e[1] for e in every], axis=0))
        self.n_faces = int(sum(faces))
        self.groups = []  # (chunk indices, box lo, box hi)
        members, count = [], 0
        for c, (box, n) in enumerate(zip(boxes, faces)):
            if box is None:
                continue
            members.append(c)
            count += n
            if count >= self.group_faces:
                self.groups.append(members)
                members, count = [], 0
        if members:
            self.groups.append(members)
        self.groups = [(g, np.min([boxes[c][0] for c in g], axis=0), np.max([boxes[c][1] for c in g], axis=0))
                       for g in self.groups]
        self.largest_group_faces = int(max(sum(faces[c] for c in g) for g, _, _ in self.groups))

    def resolution(self):
        """:func:`scan_resolution` of the joined chunks."""
        return self._median

    def close(self):
        pass

    def query(self, points, within, origins, directions):
        """:meth:`ScanSurface.query`, a group of chunks at a time (the class's text)."""
        from meshprep.core.distance import SurfaceIndex

        points = np.asarray(points, np.float64)
        origins = np.asarray(origins, np.float64)
        directions = np.asarray(directions, np.float64)
        dist = np.full(len(points), np.inf)
        hit = np.zeros((len(directions), len(origins)), bool)
        back = np.zeros_like(hit)
        t_best = np.full(hit.shape, np.inf)
        self.group_queries = []
        for members, lo, hi in self.groups:
            meshes = [self.chunks[c] for c in members]
            near = np.flatnonzero(np.all((points >= lo - within) & (points <= hi + within), axis=1))
            rays = [np.flatnonzero(_crosses(origins, d, lo, hi)) for d in directions]
            self.group_queries.append({"faces": int(sum(m.n_faces for m in meshes)), "points": int(len(near)),
                                       "rays": int(sum(len(r) for r in rays))})
            if len(near):
                first = np.cumsum([0] + [m.n_verts for m in meshes[:-1]])
                index = SurfaceIndex(np.concatenate([m.vertices for m in meshes]) - self.centre,
                                     np.concatenate([m.faces + k for m, k in zip(meshes, first)]))
                dist[near] = np.minimum(dist[near], index.nearest(points[near] - self.centre)[0])
                del index
            if not any(len(r) for r in rays):
                continue
            caster = EmbreeRays(meshes, self.threads, origin=self.ray_origin)
            try:
                normals = [np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]) for t in (m.triangles() for m in meshes)]
                for j, (d, r) in enumerate(zip(directions, rays)):
                    if not len(r):
                        continue
                    res = caster.first_hits(origins[r], np.broadcast_to(np.asarray(d, np.float32), (len(r), 3)))
                    h = np.flatnonzero(res["hit"])
                    nearer = res["t"][h] < t_best[j, r[h]]
                    h = h[nearer]
                    i = r[h]
                    t_best[j, i] = res["t"][h]
                    hit[j, i] = True
                    geom, prim = res["geom"][h], res["prim"][h]
                    facing = np.empty(len(h))
                    for g in np.unique(geom):
                        sel = geom == g
                        facing[sel] = normals[g][prim[sel]] @ d
                    back[j, i] = facing > 0
            finally:
                caster.close()
        return dist, hit, back


def _crosses(origins, direction, lo, hi, pad=1e-6):
    """(n,) bool: whether the ray from each of ``origins`` along ``direction`` (t > 0) meets
    the box [lo, hi] grown by ``pad`` × its size (slab test)."""
    size = float(np.max(hi - lo)) or 1.0
    lo, hi = lo - pad * size - 1e-9, hi + pad * size + 1e-9
    t0 = np.zeros(len(origins))
    t1 = np.full(len(origins), np.inf)
    for a in range(3):
        da = direction[a]
        if da == 0.0:
            inside = (origins[:, a] >= lo[a]) & (origins[:, a] <= hi[a])
            t1 = np.where(inside, t1, -np.inf)
            continue
        u, v = (lo[a] - origins[:, a]) / da, (hi[a] - origins[:, a]) / da
        t0 = np.maximum(t0, np.minimum(u, v))
        t1 = np.minimum(t1, np.maximum(u, v))
    return t0 <= t1


#: directions of the inside test: the upper hemisphere and the horizon (scans are open
#: towards the ground, so downward rays say nothing)
INSIDE_DIRECTIONS = np.array([[0.0, 0.0, 1.0], [0.62, 0.31, 0.72], [-0.41, -0.58, 0.70], [-0.55, 0.45, 0.70],
                              [1.0, 0.0, 0.05], [0.0, 1.0, 0.05], [-1.0, 0.0, 0.05], [0.0, -1.0, 0.05]])


def redundant_faces(mesh, scan, tol):
    """Faces of ``mesh`` lying on the scan (all corners and centroid within ``tol`` [m]) and
    faces buried inside it: from points half ``tol`` to either side of the centroid, at
    least 6 of the 8 rays along :data:`INSIDE_DIRECTIONS` hit the scan and all but at most
    one of them meet a back face first.
    (Ray parity is no test here: scans are open surfaces.)

    Returns (on, inside), each (n_faces,) bool.
    """
    tri = mesh.triangles()
    c = tri.mean(axis=1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    delta = 0.5 * tol
    directions = INSIDE_DIRECTIONS / np.linalg.norm(INSIDE_DIRECTIONS, axis=1)[:, None]
    # both sides of the face must be inside: a patch over a scan hole has the solid's
    # interior on one side only (rays through the hole see back faces)
    sides = np.concatenate([c + delta * n, c - delta * n])
    dist, hit, back = scan.query(np.concatenate([tri.reshape(-1, 3), c]), tol, sides, directions)
    on = np.all(dist[: 3 * len(tri)].reshape(-1, 3) <= tol, axis=1) & (dist[3 * len(tri):] <= tol)
    hits, backs = hit.sum(axis=0), back.sum(axis=0)
    buried = (hits >= 6) & (backs >= hits - 1)  # one stray ray (a gap, an edge) is forgiven
    inside = buried[: len(tri)] & buried[len(tri):] & ~on
    return on, inside


def scan_resolution(meshes):
    """Median edge length [m] of the scanned meshes: the scan's resolution."""
    lengths = []
    for m in meshes:
        tri = m.triangles()
        lengths.append(np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1))
    return float(np.median(np.concatenate(lengths)))


@dataclass
class FillerRepair:
    """What :func:`repair_filler` made of a filler.

    mesh : Mesh — the repaired filler
    face_src : (n_out,) int64 — each output face's input face
    vert_map : (n_in_verts,) int64 — input vertex -> output vertex, -1 if dropped
    subdivided : Mesh — the filler after step 2 (welded, deduplicated, subdivided)
    labels : (subdivided.n_faces,) int8 — what became of each subdivided face: 0 kept, 1 on the
        scan, 2 inside the scan, 3 removed for an intersection
    report : dict
    """

    mesh: Mesh
    face_src: np.ndarray
    vert_map: np.ndarray
    subdivided: Mesh
    labels: np.ndarray
    report: dict


def split_filler(filler, max_edge, scan=None, tolerance=None, threads=None):
    """:func:`repair_filler` as a tuple ``(mesh, face_src, vert_map, labels, report)``."""
    r = repair_filler(filler, max_edge, scan, tolerance, threads)
    return r.mesh, r.face_src, r.vert_map, r.labels, r.report


def repair_filler(filler, max_edge, scan=None, tolerance=None, threads=None):
    """Repair ``filler`` (Mesh); returns a :class:`FillerRepair`.

    ``scan`` : Mesh, :class:`ChunkedScan` (the scan's chunks, never joined) or None — the
    scanned surface; ``tolerance`` [m] defaults to half the scan resolution; ``threads`` casts the buried test's rays (default: every core; the result does
    not depend on it). ``labels`` (n_subdivided_faces,) says what became of each face after
    subdivision: 0 kept, 1 on the scan, 2 inside the scan, 3 removed for an intersection.
    """
    t0 = time.perf_counter()
    welded, vert_map = weld(filler)
    dup = duplicate_faces(welded.faces)
    degenerate = welded.degenerate_faces() & ~dup
    keep0 = ~dup & ~degenerate
    area_in = welded.face_areas()
    base, src0, _ = welded.submesh(keep0)
    # submesh renumbers vertices; compose the maps
    used = np.unique(welded.faces[keep0])
    renum = np.full(welded.n_verts, -1, np.int64)
    renum[used] = np.arange(len(used))
    vert_map = np.where(vert_map >= 0, renum[vert_map], -1)

    fine, src1, iterations = subdivide(base, max_edge)
    face_src = src0[src1]
    labels = np.zeros(fine.n_faces, np.int8)
    areas = fine.face_areas()
    report = {"stage": "split", "input_triangles": int(filler.n_faces), "max_edge_m": float(max_edge),
              "welded_vertices": int(filler.n_verts - welded.n_verts),
              "duplicate_faces_removed": int(dup.sum()), "duplicate_area_m2": float(area_in[dup].sum()),
              "degenerate_faces_removed": int(degenerate.sum()),
              "subdivision_iterations": int(iterations), "subdivided_triangles": int(fine.n_faces)}
    if scan is not None:
        chunked = isinstance(scan, ChunkedScan)
        resolution = scan.resolution() if chunked else scan_resolution([scan])
        tol = 0.5 * resolution if tolerance is None else float(tolerance)
        surface = scan if chunked else ScanSurface(scan, threads=threads)
        try:
            on, inside = redundant_faces(fine, surface, tol)
        finally:
            surface.close()
        report["threads"] = surface.threads
        if chunked:
            report["scan_groups"] = {"groups": len(scan.groups), "scan_triangles": scan.n_faces,
                                     "largest_group_triangles": scan.largest_group_faces,
                                     "per_group": scan.group_queries}
        labels[on], labels[inside] = 1, 2
        report.update({"scan_tolerance_m": tol, "on_scan_removed": int(on.sum()),
                       "on_scan_area_m2": float(areas[on].sum()), "inside_scan_removed": int(inside.sum()),
                       "inside_scan_area_m2": float(areas[inside].sum())})
    alive = np.flatnonzero(labels == 0)
    pairs = intersecting_pairs(fine.vertices, fine.faces[alive])
    cut = alive[cover_pairs(pairs, areas[alive])]
    labels[cut] = 3
    keep = labels == 0
    out, fsrc, vmap = fine.submesh(keep, name=f"{filler.name} (split)")
    left = intersecting_pairs(out.vertices, out.faces)
    tri = out.triangles()
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2)
    angles = min_angles_deg(out.vertices, out.faces)
    hist, bins = np.histogram(angles, bins=np.arange(0, 61, 5))
    n_in = filler.n_verts
    final_map = np.full(n_in, -1, np.int64)
    ok = vert_map >= 0
    final_map[ok] = vmap[vert_map[ok]]  # input vertices keep their subdivided index
    report.update({
        "intersecting_pairs": int(len(pairs)), "intersection_faces_removed": int(len(cut)),
        "intersection_area_m2": float(areas[cut].sum()), "intersecting_pairs_after": int(len(left)),
        "output_triangles": int(out.n_faces), "longest_edge_m": float(edges.max()) if len(edges) else 0.0,
        "min_angle_histogram": {"bins_deg": bins.tolist(), "counts": hist.tolist()},
        "min_angle_deg": float(angles.min()) if len(angles) else 0.0,
        "area_in_m2": float(area_in[~dup].sum()), "area_out_m2": float(out.face_areas().sum()),
        "seconds": round(time.perf_counter() - t0, 3)})
    return FillerRepair(out, face_src[fsrc], final_map, fine, labels, report)
