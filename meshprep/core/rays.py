"""One ray-casting facade: the only place an Embree scene is built (:func:`embree_scene`,
its flags set explicitly), an Embree backend queried in large batches on a thread pool
(:class:`EmbreeRays`), and a slow, obviously-correct numpy reference for tests
(:class:`NumpyRays`). cull's caster, split's scan surface, bake's shadow and transfer rays
all cast through it.

Coordinates are shifted to the scene's centre before the float32 conversion, so that
georeferenced scenes (10^6 m) keep millimetre precision inside Embree.
"""

import os

import numpy as np

from meshprep.core import tolerance
from meshprep.infra.executors import Threads

CHUNK = 262_144  # rays per Embree call: large batches, bounded memory


def available_cores():
    """int: the cores this process may run on (its CPU affinity where the OS tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def resolve_threads(threads=None):
    """int: ``threads`` (>= 1), or every available core when None."""
    if threads is None:
        return available_cores()
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    return threads


#: the environment variables the compiled libraries below read for their thread count
LIBRARY_THREADS = ("IGL_NUM_THREADS",)


def pin_library_threads(threads, force=False):
    """Give libigl (the distance queries of lod and split) ``threads`` threads, unless the
    environment already says how many: ``--threads 1`` is then one core, not one Python
    thread beside libigl's threads on every core (the medium scene's streamed lod, one
    thread: 71.8 s on 84.3 s of CPU unpinned, 82.4 s on 82.4 s pinned). libigl reads the
    variable at its first query in the process, so this is called before any work, and a
    later call in the same process changes nothing. ``threads`` None (every core) leaves
    the libraries' own default; ``force`` overrides the environment (a worker process of a
    pool, one core each, which inherits its parent's count)."""
    if threads is None:
        return
    for name in LIBRARY_THREADS:
        if force:
            os.environ[name] = str(resolve_threads(threads))
        else:
            os.environ.setdefault(name, str(resolve_threads(threads)))


def embree_scene(parts, robust=True):
    """An Embree scene of ``parts``: a list of ``(vertices, faces)`` — (n_verts, 3) float
    [m] already in the caller's local frame, (n_faces, 3) int — one geometry each, geometry
    ids in list order.

    ``robust`` sets ``RTC_SCENE_FLAG_ROBUST`` (watertight traversal: a ray through an edge
    two faces share hits one of them instead of slipping between). Every stage casts robust
    rays: a ray that slipped through an edge would see past the surface. The scene is
    built (its BVH) at the first query.
    """
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene(robust=bool(robust))
    for vertices, faces in parts:
        TriangleMesh(scene, np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.int32))
    return scene


class EmbreeRays:
    """Ray queries against a list of meshes (each a Mesh); geometry ids follow the list.

    Parameters
    ----------
    meshes : list of Mesh or None (None and empty meshes are left out)
    threads : int or None — worker threads for large queries (default: every core);
        results do not depend on it
    origin : (3,) float [m] or None — Embree's frame is the scene shifted by it (float32
        there); default the centre of the meshes' box. Scenes built in turn from parts of one
        model share its origin, so their float32 vertices are those of the whole model's scene.
    """

    def __init__(self, meshes, threads=None, origin=None):
        meshes = [m for m in meshes if m is not None and m.n_faces]
        if not meshes:
            raise ValueError("no triangles to cast rays against")
        lo = np.min([m.vertices.min(axis=0) for m in meshes], axis=0)
        hi = np.max([m.vertices.max(axis=0) for m in meshes], axis=0)
        self.origin = 0.5 * (lo + hi) if origin is None else np.asarray(origin, np.float64).reshape(3)
        self.extent = float(np.max(hi - lo))
        self.scene = embree_scene([(m.vertices - self.origin, m.faces) for m in meshes])
        self.threads = resolve_threads(threads)
        self._pool = Threads(self.threads) if self.threads > 1 else None
        self.rays_cast = 0

    def close(self):
        """Stop the worker threads (the scene stays usable from the calling thread)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def local(self, points):
        """(n, 3) float32: ``points`` [m] in Embree's frame (shifted to the scene's centre)."""
        return np.ascontiguousarray(np.asarray(points, np.float64) - self.origin, np.float32)

    def map(self, job, tasks):
        """``job(task)`` for every task, on the worker threads when there are several:
        a list of the results in task order. ``job`` may call :meth:`occluded_raw` (Embree
        releases the GIL), and must write only what its task owns."""
        if self._pool is not None:
            return self._pool.map(job, tasks)
        return [job(t) for t in tasks]

    def occluded_raw(self, origins32, directions32):
        """Embree's occlusion query as it answers it: (n,) int32, -1 where a ray is free.
        Rays are float32 (n, 3) in Embree's frame (:meth:`local`); one call, this thread.
        The caller counts the rays (:attr:`rays_cast`)."""
        return self.scene.run(origins32, directions32, query="OCCLUDED")

    def _batches(self, n):
        return [slice(s, min(s + CHUNK, n)) for s in range(0, n, CHUNK)]

    def _run(self, origins, directions, query):
        o = self.local(origins)
        d = np.ascontiguousarray(directions, np.float32)
        self.rays_cast += len(o)
        if query == "OCCLUDED":
            def job(sl):
                return self.scene.run(o[sl], d[sl], query="OCCLUDED")
        else:
            def job(sl):
                return self.scene.run(o[sl], d[sl], query="INTERSECT", output=1)
        return self.map(job, self._batches(len(o)))

    def occluded(self, origins, directions):
        """(n,) bool: whether each ray (origins (n, 3) [m], unit directions (n, 3)) hits anything."""
        if len(origins) == 0:
            return np.zeros(0, bool)
        return np.concatenate([p != -1 for p in self._run(origins, directions, "OCCLUDED")])

    def first_hits(self, origins, directions):
        """First hits: dict of (n,) arrays ``hit`` bool, ``geom``, ``prim`` int64, ``u``, ``v``
        (barycentrics of vertices 1 and 2), ``t`` [m]."""
        if len(origins) == 0:
            z = np.zeros(0)
            return {"hit": z.astype(bool), "geom": z.astype(np.int64), "prim": z.astype(np.int64), "u": z, "v": z, "t": z}
        parts = self._run(origins, directions, "INTERSECT")
        cat = {k: np.concatenate([p[k] for p in parts]) for k in ("geomID", "primID", "u", "v", "tfar")}
        hit = cat["geomID"] >= 0
        return {"hit": hit, "geom": cat["geomID"].astype(np.int64), "prim": cat["primID"].astype(np.int64),
                "u": cat["u"].astype(np.float64), "v": cat["v"].astype(np.float64), "t": cat["tfar"].astype(np.float64)}


class NumpyRays:
    """Brute-force Möller–Trumbore over every triangle: the reference for small tests."""

    threads = 1

    def __init__(self, meshes):
        self.meshes = [m for m in meshes if m is not None and m.n_faces]
        self.rays_cast = 0

    def first_hits(self, origins, directions, eps=tolerance.REFERENCE_MIN_T):
        o = np.asarray(origins, np.float64)
        d = np.asarray(directions, np.float64)
        n = len(o)
        best = {"hit": np.zeros(n, bool), "geom": np.full(n, -1), "prim": np.full(n, -1), "u": np.zeros(n),
                "v": np.zeros(n), "t": np.full(n, np.inf)}
        self.rays_cast += n
        for g, m in enumerate(self.meshes):
            tri = m.triangles()
            a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            for i in range(n):
                h = np.cross(d[i], e2)
                det = np.einsum("ij,ij->i", e1, h)
                ok = np.abs(det) > 1e-14
                inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
                s = o[i] - a
                u = np.einsum("ij,ij->i", s, h) * inv
                q = np.cross(s, e1)
                v = (q @ d[i]) * inv
                t = np.einsum("ij,ij->i", q, e2) * inv
                good = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps)
                if good.any():
                    k = np.flatnonzero(good)[np.argmin(t[good])]
                    if t[k] < best["t"][i]:
                        best["hit"][i], best["geom"][i], best["prim"][i] = True, g, k
                        best["u"][i], best["v"][i], best["t"][i] = u[k], v[k], t[k]
        return best

    def occluded(self, origins, directions):
        return self.first_hits(origins, directions)["hit"]
