"""One ray-casting facade: an Embree backend (embreex's scene API, built once, queried in
large batches on both cores) and a slow, obviously-correct numpy reference for tests.

Coordinates are shifted to the scene's centre before the float32 conversion, so that
georeferenced scenes (10^6 m) keep millimetre precision inside Embree.
"""

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

CHUNK = 262_144  # rays per Embree call: large batches, bounded memory


class EmbreeRays:
    """Ray queries against a list of meshes (each a Mesh); geometry ids follow the list."""

    def __init__(self, meshes, threads=None):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        meshes = [m for m in meshes if m is not None and m.n_faces]
        if not meshes:
            raise ValueError("no triangles to cast rays against")
        lo = np.min([m.vertices.min(axis=0) for m in meshes], axis=0)
        hi = np.max([m.vertices.max(axis=0) for m in meshes], axis=0)
        self.origin = 0.5 * (lo + hi)
        self.extent = float(np.max(hi - lo))
        self.scene = rtcore_scene.EmbreeScene()
        for m in meshes:
            TriangleMesh(self.scene, np.ascontiguousarray(m.vertices - self.origin, np.float32),
                         np.ascontiguousarray(m.faces, np.int32))
        self.threads = threads or min(2, os.cpu_count() or 1)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_cast = 0

    def close(self):
        """Stop the worker threads (the scene stays usable from the calling thread)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def local(self, points):
        """(n, 3) float32: ``points`` [m] in Embree's frame (shifted to the scene's centre)."""
        return np.ascontiguousarray(np.asarray(points, np.float64) - self.origin, np.float32)

    def occluded_local_async(self, origins32, directions32):
        """Start :meth:`occluded_local` on the thread pool; returns a function that waits
        and gives the (n,) bool result, so the caller can prepare the next batch meanwhile.
        The arrays must stay untouched until then."""
        n = len(origins32)
        self.rays_cast += n
        batches = self._batches(n)

        def job(sl):
            return self.scene.run(origins32[sl], directions32[sl], query="OCCLUDED") != -1

        if self._pool is None or not batches:
            result = np.concatenate([job(sl) for sl in batches]) if batches else np.zeros(0, bool)
            return lambda: result
        futures = [self._pool.submit(job, sl) for sl in batches]
        return lambda: np.concatenate([f.result() for f in futures])

    def occluded_local(self, origins32, directions32):
        """:meth:`occluded` for rays already in Embree's frame (float32, contiguous), in
        CHUNK-sized batches shared out to the threads as they come free (load balance)."""
        n = len(origins32)
        self.rays_cast += n
        if n == 0:
            return np.zeros(0, bool)
        batches = self._batches(n)

        def job(sl):
            return self.scene.run(origins32[sl], directions32[sl], query="OCCLUDED") != -1

        if self._pool is not None and len(batches) > 1:
            return np.concatenate(list(self._pool.map(job, batches)))
        return np.concatenate([job(sl) for sl in batches])

    def _batches(self, n):
        return [slice(s, min(s + CHUNK, n)) for s in range(0, n, CHUNK)]

    def _run(self, origins, directions, query):
        o = np.ascontiguousarray(np.asarray(origins, np.float64) - self.origin, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        self.rays_cast += len(o)
        batches = self._batches(len(o))
        if query == "OCCLUDED":
            def job(sl):
                return self.scene.run(o[sl], d[sl], query="OCCLUDED")
        else:
            def job(sl):
                return self.scene.run(o[sl], d[sl], query="INTERSECT", output=1)
        if self._pool is not None and len(batches) > 1:
            parts = list(self._pool.map(job, batches))
        else:
            parts = [job(sl) for sl in batches]
        return parts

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

    def __init__(self, meshes):
        self.meshes = [m for m in meshes if m is not None and m.n_faces]
        self.rays_cast = 0

    def first_hits(self, origins, directions, eps=1e-9):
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
