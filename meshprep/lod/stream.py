"""The enforced lod: the model read a chunk at a time, spooled to disk, simplified a tile at a time.

This is meshprep's one enforced lod. A scan of tens of millions of triangles comes as chunk
files; :func:`lod_streamed` never joins them. A mesh held in memory
(:func:`meshprep.lod.model.lod`, the stage's ``--no-stream``) is a store of one chunk, cut
into tiles by median planes when it is read:

1. **Reading** (:class:`ChunkStore`): each chunk is read once, its own vertices welded
   (:func:`~meshprep.core.mesh.weld`), its vertices numbered and a 64-bit digest of each one's
   weld key kept (8 bytes a vertex); its faces are banded by their distance to the room
   (the band of a face does not depend on the farthest face) and the chunk is written to a
   spool folder. Once every chunk is read, the copies of one key in two chunks — the border
   copies that chunk files duplicate, and points that two parts of the scan share inside a
   chunk — are found by their digests, compared exactly and made one vertex: the topology
   of the joined chunks welded. What stays in memory is small: those shared vertices (their
   aliases, chunks and normals' sums), the input's boundary edges, and per chunk and band a
   face count, a box and a centroid.
2. **Tiles** (:class:`StreamedBand`): a band's tiles are groups of whole chunks (median
   bisection of the chunks' centroids in the band, weighted by their faces; a chunk with more
   faces in the band than a tile holds is cut by :func:`~meshprep.lod.bands.tiles` when it is
   read), each read back from the spool when a worker is free and enforced against its own
   input (:func:`~meshprep.lod.bands.enforce_piece`), its border locked, on one of the
   schedulers (:func:`~meshprep.lod.bands._tiles_at_once`: this process, worker processes or
   a cluster's tasks). Worker processes on this machine read their
   tiles and seam pieces from the spool themselves (:meth:`ChunkStore.share`, a
   :class:`~meshprep.lod.bands.Task` each); a cluster's workers, which may not see the spool, are
   sent the arrays.
3. **Seams**: the tiles' output near the tile borders is cut into pieces; each piece is
   enforced against the input faces around it, read from the chunks whose box in the band
   meets it, with the output around them as context, and the pieces are checked where they
   meet (:func:`~meshprep.lod.bands.take_back`).

The process holds a few tiles' input, the band's output and the bookkeeping above — the
memory grows with the tile size and the output, not with the input (``tests/test_stream.py``
measures it). The result depends on how the model is cut into chunks (a band's tiles are
groups of whole chunks), not on the thread count: the same on one thread, on worker
processes and on a cluster.
"""

import contextlib
import pickle
import shutil
import tempfile
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from meshprep.core.certified import triangle_boxes, triangle_spheres, within
from meshprep.core.colour import DEFAULT_ALBEDO, FILLER_ALBEDO
from meshprep.core.geometry import boundary_edges
from meshprep.core.mesh import Mesh, row_digests, weld
from meshprep.core.normals import normalise, vertex_normal_sums
from meshprep.infra.compiled import jit
from meshprep.lod.bands import (
    SEAM_RINGS,
    TILE_FACES,
    UV_TEXELS,
    Task,
    _overlaps,
    _tiles_at_once,
    band_figures,
    band_limits,
    enforce_piece,
    face_room_distance,
    hausdorff_in_pixels,
    here,
    non_manifold_vertices,
    pixel_angle,
    take_back,
    tile_processes,
    tiles,
    vertex_rings,
)

#: a part that comes as one mesh (the filler, the ground) is cut into voxel chunks of about
#: this many faces, so that it is read back a tile at a time too
PART_CHUNK_FACES = 50_000
#: chunks read back from the spool are kept for the next tiles and pieces (a seam piece
#: along a tile border meets twenty chunks or so), up to this many tiles' faces in all
CACHED_TILES = 10


def _hash_rows(rows, salt):
    """(n,) uint64: :func:`meshprep.core.mesh.row_digests` of the rows with ``salt``."""
    return row_digests(rows, salt)


def _twins(V32, attrs, n_uv):
    """(n,) bool: the vertices of a job that share their float32 position (and texture
    coordinates) with another: points closer than float32 resolves that the exact weld left
    apart (a scan's near-duplicates). meshoptimizer takes vertices at one position for the
    two sides of a seam and may move a border vertex along it, opening a crack, so they are
    locked (a UV seam's two sides differ in their coordinates: not locked)."""
    if not len(V32):
        return np.zeros(0, bool)
    key = np.hstack([V32, attrs[:, attrs.shape[1] - n_uv:]]) if n_uv else V32
    h = _hash_rows(key, 0)  # equal digests, equal keys but for a collision (then one more lock)
    order = np.argsort(h, kind="stable")
    same = np.flatnonzero(h[order[1:]] == h[order[:-1]])
    out = np.zeros(len(V32), bool)
    out[order[same]] = out[order[same + 1]] = True
    return out


def _rows_in(rows, table):
    """(n,) bool: which of the rows (n, 2) int64 are rows of ``table`` (m, 2) int64."""
    if not len(rows) or not len(table):
        return np.zeros(len(rows), bool)
    a = np.ascontiguousarray(rows).view([("a", np.int64), ("b", np.int64)]).ravel()
    t = np.ascontiguousarray(table).view([("a", np.int64), ("b", np.int64)]).ravel()
    return np.isin(a, t)


@jit
def _band_boxes(V, F, band, n):
    """Per band (0 .. n - 1): its faces, their corners' box (lo, hi) and mean."""
    count = np.zeros(n, np.int64)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    total = np.zeros((n, 3))
    for t in range(F.shape[0]):
        b = band[t]
        count[b] += 1
        for m in range(3):
            for k in range(3):
                x = V[F[t, m], k]
                lo[b, k] = min(lo[b, k], x)
                hi[b, k] = max(hi[b, k], x)
                total[b, k] += x
    for b in range(n):
        if count[b]:
            total[b] /= 3.0 * count[b]
    return count, lo, hi, total


def _chunk_arrays(w, part, box, all_limits, max_faces, path, known=None):
    """One welded chunk ``w`` (Mesh, faces) spooled to ``path`` (npz): its positions, faces,
    normals' sums, bands (by the faces' distance to ``box``), albedo, texture coordinates and
    atlas per vertex (the chunk's own numbers: the store keeps each chunk's map to its
    atlases, :meth:`ChunkStore._record`), and its faces cut into tiles where a band of it
    holds more than ``max_faces`` (its vertices' numbers are the store's: the chunk's first
    number on). Returns the figures the store keeps: with the atlases' keys, the atlases
    whose key is not in ``known`` (a set; None: every atlas) and the faces on each atlas."""
    V, F = w.vertices, w.faces
    used = np.unique(F)
    lo, hi = V[used].min(axis=0), V[used].max(axis=0)
    uv = np.zeros((len(V), 2)) if w.uv is None else w.uv.astype(np.float64)
    keys = [t.key() for t in w.textures] if w.uv is not None else []
    mat = np.full((len(V), 1), -1.0)
    if w.uv is not None:  # in the digest an atlas is its key's first 52 bits: the same in every process
        ids = np.array([float(int(k[:13], 16)) for k in keys] + [-1.0])  # ids[-1] = -1
        mat = ids[w.material][:, None]
    hashes = _hash_rows(np.hstack([V, uv, mat]), part)  # the weld's key, as weld() makes it
    N = vertex_normal_sums(V, F)
    dist = face_room_distance(w, box)
    band = np.searchsorted(all_limits, dist, side="right") - 1
    arrays = {"V": V, "F": F, "band": band.astype(np.int16), "N": N}
    if w.albedo is not None:
        arrays["albedo"] = w.albedo
    atlas_faces = None
    if w.uv is not None:
        arrays.update(uv=w.uv, material=w.material)
        fm = w.material[F[:, 0]]
        atlas_faces = np.bincount(fm[fm >= 0], minlength=len(keys))
    bands = {}
    count, lo_b, hi_b, mean_b = _band_boxes(np.ascontiguousarray(V, np.float64), np.ascontiguousarray(F, np.int64),
                                            band, len(all_limits))
    for b in np.flatnonzero(count).tolist():
        bands[b] = (int(count[b]), lo_b[b], hi_b[b], mean_b[b])
        idx = np.flatnonzero(band == b)
        if len(idx) > max_faces:  # a chunk larger than a tile: its own tiles
            cut = tiles(V, F[idx], max_faces)
            arrays[f"cut{b}"] = np.concatenate(cut)
            arrays[f"cut{b}_at"] = np.cumsum([0] + [len(x) for x in cut])
    path = Path(path)
    np.savez(path, **arrays)
    textures = {k: t for k, t in zip(keys, w.textures) if known is None or k not in known}
    return {"file": path, "faces": len(F), "verts": len(V), "lo": lo, "hi": hi, "bands": bands, "hashes": hashes,
            "max_distance": float(dist.max()), "albedo": w.albedo is not None, "name": w.name,
            "bytes": path.stat().st_size, "uv": w.uv is not None, "atlas_keys": keys, "atlases": textures,
            "atlas_faces": atlas_faces}


def _read_chunk(item, units, part, box, all_limits, max_faces, path, known):
    """A worker's :func:`_chunk_arrays` of one chunk (a Mesh, or a file read here; its
    atlases sent back where their key is not in ``known``); None where it has no faces once
    welded (the store skips it)."""
    if isinstance(item, Mesh):
        mesh = item
    else:
        from meshprep.formats.meshio import load_mesh

        mesh = load_mesh(item, units)
    w, _ = weld(mesh)
    if not len(w.faces):
        return None
    return _chunk_arrays(w, part, box, all_limits, max_faces, path, known)


class ChunkStore:
    """The model's parts read a chunk at a time into a spool folder (see the module's text).

    ``add(name, meshes)`` reads one part (``"scan"``: its chunks), ``add_mesh(name, mesh)``
    one that comes as one mesh (``"filler"``, ``"ground"``: cut into voxel chunks here);
    ``finish()`` welds the copies of a point within a part, never between parts (the filler and the ground
    stay apart from the scan). ``close()`` removes the
    spool; the store is also a context manager.
    """

    def __init__(self, box, first_band=10.0, max_faces=TILE_FACES, workdir=None, cache_tiles=CACHED_TILES):
        self.box, self.first_band, self.max_faces = box, float(first_band), int(max_faces)
        self.all_limits = band_limits(np.inf, first_band)
        self.origin = 0.5 * (np.asarray(box.min, np.float64) + np.asarray(box.max, np.float64))
        self.dir = Path(tempfile.mkdtemp(prefix="meshprep-lod-", dir=workdir))
        self.chunks = []  # per chunk: file, part, faces, first face number, {band: (count, lo, hi, centroid)}
        self.parts = []  # (name, first vertex number, first face number)
        self.n_verts = self.n_faces = 0
        self._hashes = []  # per chunk: a 64-bit digest of each vertex's weld key (8 bytes a vertex)
        self.textures, self._atlas = [], {}
        self.any_albedo = self.any_uv = self.textured = False
        self.max_distance = 0.0
        self.lo, self.hi = np.full(3, np.inf), np.full(3, -np.inf)
        self.part_bounds, self.part_faces = {}, {}  # part -> (lo, hi), faces
        self.textured_faces, self.atlases_used = 0, set()
        self.spool_bytes = 0
        self.read_seconds = 0.0
        self._files = 0  # spool files written
        self._cache = OrderedDict()
        self.cache_faces = cache_tiles * self.max_faces
        self.loads = 0  # chunks read back from the spool
        self.reader = False  # a worker's copy (see share()): never removes the spool

    def __getstate__(self):  # what a worker needs to read the spool back (no cache, no atlases)
        state = self.__dict__.copy()
        state.update(_cache=None, _hashes=None, textures=None, _atlas=None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._cache, self.reader = OrderedDict(), True

    def share(self):
        """After :meth:`finish`: the store's state written beside its chunks, so that the
        worker processes of this machine read them back themselves (:func:`_store_at`);
        returns the spool folder (str)."""
        with open(self.dir / "store.pkl", "wb") as f:
            pickle.dump(self, f, protocol=pickle.HIGHEST_PROTOCOL)
        return str(self.dir)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        self._cache.clear()
        if not self.reader:
            shutil.rmtree(self.dir, ignore_errors=True)

    # -- reading ------------------------------------------------------------------------

    def add(self, name, meshes, workers=None):
        """Read the part ``name`` from ``meshes`` (an iterable of Mesh, read one at a time).
        ``workers`` (:func:`~meshprep.lod.bands.tile_processes`): the chunks are welded, banded and
        spooled by the worker processes, at the same time (a sequence of files,
        :class:`~meshprep.pipelines.artefacts.MeshFiles`, is read by them too); the chunks
        are numbered in reading order all the same, so the store is the one this process
        alone makes. An atlas comes back from a worker once (its key unknown here when the
        chunk was sent); a textured Mesh given in memory is read here, where its atlases are."""
        self.parts.append((name, self.n_verts, self.n_faces))
        part = len(self.parts) - 1
        if workers is None:
            for mesh in meshes:
                self._add(mesh, part)
            return
        t, before = time.perf_counter(), self.read_seconds
        files = getattr(meshes, "paths", None)
        if files is not None:
            from meshprep.infra.progress import Silent

            with (meshes.progress or Silent()).task(meshes.label, total=len(files)) as advance:
                self._add_on(workers, [str(f) for f in files], part, getattr(meshes, "units", "m"), advance)
        else:
            self._add_on(workers, meshes, part, "m", None)
        self.read_seconds = before + time.perf_counter() - t  # the wall time: the chunks read at once

    def _add_on(self, workers, items, part, units, advance):
        """:meth:`add` on ``workers``: ``items`` are Mesh or file paths; at most two a worker
        in flight, recorded in order."""
        from collections import deque

        inflight = deque()

        def record():
            item, fut = inflight.popleft()
            if fut is None:
                self._add(item, part)
            else:
                meta = fut.result()
                if meta is not None:
                    self._record(meta, part)
            if advance is not None:
                advance()

        for item in items:
            if isinstance(item, Mesh) and item.uv is not None:
                fut = None  # read here, in its turn: its atlases are here already
            else:
                path = self.dir / f"{self._next_file()}.npz"
                fut = workers.pool.submit(_read_chunk, item, units, part, self.box, self.all_limits, self.max_faces,
                                          path, set(self._atlas))
            inflight.append((item, fut))
            while len(inflight) > workers.slots:
                record()
        while inflight:
            record()

    def _next_file(self):
        self._files += 1
        return self._files - 1

    def add_mesh(self, name, mesh, workers=None):
        """A part that comes as one mesh, cut into voxel chunks of about
        :data:`PART_CHUNK_FACES` faces (their border copies welded again here)."""
        from meshprep.core.chunks import iter_voxel_chunks

        if mesh is None or not mesh.n_faces:
            return
        cells = int(np.ceil(np.sqrt(mesh.n_faces / PART_CHUNK_FACES)))
        size = float(np.ptp(mesh.vertices, axis=0).max()) / max(cells, 1) * (1 + 1e-9) or 1.0
        pieces = (sub for _, sub, _ in iter_voxel_chunks(mesh, size)) if cells > 1 else [mesh]
        self.add(name, pieces, workers)

    def _add(self, mesh, part):
        t = time.perf_counter()
        w, _ = weld(mesh)
        if not len(w.faces):
            return
        meta = _chunk_arrays(w, part, self.box, self.all_limits, self.max_faces,
                             self.dir / f"{self._next_file()}.npz", set(self._atlas))
        self._record(meta, part)
        self.read_seconds += time.perf_counter() - t

    def _record(self, meta, part):
        """A chunk spooled (:func:`_chunk_arrays`' figures) becomes the store's next chunk:
        its vertices numbered after the last chunk's."""
        atlas = None
        if meta["uv"]:  # the chunk's atlases -> the store's, new ones kept
            self.any_uv = True
            atlas = np.full(len(meta["atlas_keys"]) + 1, -1, np.int32)  # atlas[-1] = -1
            for k, key in enumerate(meta["atlas_keys"]):
                if key not in self._atlas:
                    self._atlas[key] = len(self.textures)
                    self.textures.append(meta["atlases"][key])
                atlas[k] = self._atlas[key]
            on = np.flatnonzero(meta["atlas_faces"])
            self.textured |= bool(len(on))
            self.textured_faces += int(meta["atlas_faces"].sum())
            self.atlases_used.update(atlas[on].tolist())
        lo, hi = meta["lo"], meta["hi"]
        self.lo, self.hi = np.minimum(self.lo, lo), np.maximum(self.hi, hi)
        plo, phi = self.part_bounds.get(part, (lo, hi))
        self.part_bounds[part] = (np.minimum(plo, lo), np.maximum(phi, hi))
        self.part_faces[part] = self.part_faces.get(part, 0) + meta["faces"]
        self.any_albedo |= meta["albedo"]
        self._hashes.append(meta["hashes"])
        self.max_distance = max(self.max_distance, meta["max_distance"])
        self.spool_bytes += meta["bytes"]
        self.chunks.append({"file": meta["file"], "part": part, "faces": meta["faces"], "face0": self.n_faces,
                            "bands": meta["bands"], "name": meta["name"], "gid0": self.n_verts,
                            "verts": meta["verts"], "atlas": atlas})
        self.n_verts += meta["verts"]
        self.n_faces += meta["faces"]

    def texture_summary(self):
        """The input's atlases and textured triangles, as :meth:`Mesh.texture_summary` says
        them (None where untextured)."""
        if not self.textured:
            return None
        return {"atlases": len(self.atlases_used), "textured_triangles": int(self.textured_faces),
                "atlas_texels": int(sum(self.textures[k].size[0] * self.textures[k].size[1]
                                        for k in self.atlases_used))}

    def finish(self):
        """After the last part: the weld across chunks, the border vertices' normals (summed
        over their chunks), the input's boundary edges, the band limits.

        Every vertex was numbered in reading order; the vertices of two chunks with one weld
        key (the part, the exact position, texture coordinates and atlas — the key of
        :func:`~meshprep.core.mesh.weld`) are one vertex: the digests of every key are sorted, the
        keys of equal digests compared exactly (read again from the spool), and each copy
        after the first becomes an alias of the first. Copies are found wherever they lie —
        on a chunk's boundary (the copies chunk files duplicate) or inside it (two parts of
        the scan touching there) —, so the model's topology is that of the joined chunks
        welded. The aliases, the shared vertices' chunks and normals stay in memory."""
        if not self.chunks:
            raise ValueError("the model has no faces")
        H = np.concatenate(self._hashes)
        self._hashes = None
        order = np.argsort(H, kind="stable")
        same = np.flatnonzero(H[order[1:]] == H[order[:-1]])
        cand = np.unique(np.concatenate([order[same], order[same + 1]]))  # vertex numbers
        del H, order
        keys, sums, owner, number = [], [], [], []
        for c, ch in enumerate(self.chunks):
            i = cand[(cand >= ch["gid0"]) & (cand < ch["gid0"] + ch["verts"])] - ch["gid0"]
            if not len(i):
                continue
            with np.load(ch["file"]) as z:
                V, N = z["V"][i], z["N"][i]
                uv = z["uv"][i].astype(np.float64) if "uv" in z.files else np.zeros((len(i), 2))
                mat = ch["atlas"][z["material"][i, None]].astype(np.float64) if "material" in z.files else \
                    np.full((len(i), 1), -1.0)
            keys.append(np.hstack([np.full((len(i), 1), float(ch["part"])), V + 0.0, uv, mat]))
            sums.append(N)
            owner.append(np.full(len(i), c, np.int64))
            number.append(i + ch["gid0"])
        if keys:
            K = np.concatenate(keys)
            _, first, group = np.unique(K, axis=0, return_index=True, return_inverse=True)
            group = group.reshape(-1)
            number, owner, sums = np.concatenate(number), np.concatenate(owner), np.concatenate(sums)
            canon = number[first][group]  # the first copy read (the smallest number) of each key
            size = np.bincount(group)
            shared = size[group] > 1
            moved = shared & (canon != number)
            o = np.argsort(number[moved])
            self.alias_from, self.alias_to = number[moved][o], canon[moved][o]
            total = np.zeros((len(first), 3))
            np.add.at(total, group, sums)
            many = np.flatnonzero(size > 1)  # the keys of two copies or more, by their first copy
            o = np.argsort(number[first[many]])
            self.border_gid = number[first[many]][o]
            self.border_normal = normalise(total[many][o])
            g, ch = canon[shared], owner[shared]
            o = np.lexsort((ch, g))
            self.border_pairs = np.stack([g[o], ch[o]], axis=1)  # (vertex, chunk), by vertex
        else:
            self.alias_from = self.alias_to = self.border_gid = np.zeros(0, np.int64)
            self.border_normal = np.zeros((0, 3))
            self.border_pairs = np.zeros((0, 2), np.int64)
        self.boundary = self._boundary_edges()
        self.limits = band_limits(self.max_distance, self.first_band)
        self.n_uv = 2 if self.textured else 0  # texture coordinates in the attributes
        return self

    def canonical(self, gid):
        """Vertex numbers with every copy replaced by its first (:meth:`finish`)."""
        gid = np.array(gid, np.int64, copy=True)
        if len(self.alias_from) and gid.size:
            at = np.minimum(np.searchsorted(self.alias_from, gid), len(self.alias_from) - 1)
            hit = self.alias_from[at] == gid
            gid[hit] = self.alias_to[at[hit]]
        return gid

    def _boundary_edges(self):
        """(n, 2) int64, rows sorted: the edges of exactly one face of the whole model. An edge
        with a vertex no other chunk holds is in this chunk alone; the edges between shared
        vertices are counted over every chunk that holds them."""
        sole, cross, counts = [], [], []
        n_all = max(self.n_verts, 1)
        shared = np.zeros(n_all, bool)  # a table, not np.isin: a lookup a key instead of a sort a chunk
        shared[self.border_gid] = True
        for ch in self.chunks:
            with np.load(ch["file"]) as z:
                F = self.canonical(ch["gid0"] + np.arange(ch["verts"], dtype=np.int64))[z["F"]]
            a, b = F.reshape(-1), F[:, [1, 2, 0]].reshape(-1)
            keys, n = np.unique(np.minimum(a, b) * n_all + np.maximum(a, b), return_counts=True)
            both = shared[keys // n_all] & shared[keys % n_all]
            sole.append(keys[~both & (n == 1)])
            cross.append(keys[both])
            counts.append(n[both])
        cross = np.concatenate(cross)
        if len(cross):
            keys, inverse = np.unique(cross, return_inverse=True)
            sole.append(keys[np.bincount(inverse.reshape(-1), np.concatenate(counts)) == 1])
        out = np.sort(np.concatenate(sole))
        return np.stack([out // n_all, out % n_all], axis=1)

    # -- reading back -------------------------------------------------------------------

    def load(self, c):
        """Chunk ``c`` from the spool: positions (float64, absolute), numbers, faces, bands,
        attributes (albedo, unit normal, texture coordinates; float32), atlas per vertex."""
        hit = self._cache.get(c)
        if hit is not None:
            self._cache.move_to_end(c)
            return hit
        self.loads += 1
        with np.load(self.chunks[c]["file"]) as z:
            d = {k: z[k] for k in z.files}
        ch = self.chunks[c]
        d["gid"] = self.canonical(ch["gid0"] + np.arange(ch["verts"], dtype=np.int64))
        N = normalise(d.pop("N"))
        if len(self.border_gid):  # a vertex other chunks hold too: the normal of all its faces
            at = np.minimum(np.searchsorted(self.border_gid, d["gid"]), len(self.border_gid) - 1)
            on = self.border_gid[at] == d["gid"]
            N[on] = self.border_normal[at[on]]
        n = len(d["V"])
        if "albedo" not in d:
            fill = FILLER_ALBEDO if self.chunks[c]["part"] and self.any_albedo else DEFAULT_ALBEDO
            d["albedo"] = np.broadcast_to(np.asarray(fill, np.float32), (n, 3))
        cols = [d["albedo"], N.astype(np.float32)]
        if self.textured:
            cols.append(d["uv"] if "uv" in d else np.zeros((n, 2), np.float32))
        d["attrs"] = np.ascontiguousarray(np.hstack(cols).astype(np.float32))
        d["material"] = ch["atlas"][d["material"]] if "material" in d else np.full(n, -1, np.int32)
        self._cache[c] = d
        while len(self._cache) > 1 and sum(self.chunks[k]["faces"] for k in self._cache) > self.cache_faces:
            self._cache.popitem(last=False)
        return d

    def band_faces(self, c, b):
        """Chunk ``c``'s faces in band ``b`` (indices into its faces)."""
        return np.flatnonzero(self.load(c)["band"] == b)

    def band_boxes(self, c, b):
        """Chunk ``c``'s faces in band ``b`` and their boxes (in the measure's frame, around
        :attr:`origin`), kept with the chunk while it is in the cache."""
        d = self.load(c)
        if ("boxes", b) not in d:
            idx = self.band_faces(c, b)
            d[("boxes", b)] = (idx, *triangle_boxes(np.ascontiguousarray(d["V"], np.float64),
                                                    np.ascontiguousarray(d["F"][idx], np.int64), self.origin))
        return d[("boxes", b)]

    def band_non_manifold(self, c, b):
        """The numbers of the vertices of chunk ``c``'s non-manifold edges in band ``b`` (edges
        of three faces or more; :func:`~meshprep.lod.bands.non_manifold_vertices`), kept with
        the chunk while it is in the cache: a chunk cut into many tiles is looked at once."""
        d = self.load(c)
        if ("nm", b) not in d:
            whole = self.gather([(c, None)], b)
            d[("nm", b)] = whole["gid"][non_manifold_vertices(whole["F"], len(whole["gid"]))]
        return d[("nm", b)]

    def gather(self, parts, b):
        """The faces of band ``b`` in ``parts`` (chunk, face indices or None for the chunk's
        whole band) on their own vertices: (vertex numbers (sorted), positions, attributes,
        atlas, faces (local), the faces' global numbers)."""
        gids, pos, att, mat, faces, ids = [], [], [], [], [], []
        for c, sel in parts:
            d = self.load(c)
            idx = self.band_faces(c, b) if sel is None else sel
            Fc = d["F"][idx]
            u = np.unique(Fc)
            gids.append(d["gid"][u])
            pos.append(d["V"][u])
            att.append(d["attrs"][u])
            mat.append(d["material"][u])
            faces.append(d["gid"][Fc])
            ids.append(self.chunks[c]["face0"] + idx)
        return _table(gids, pos, att, mat, faces, ids)

    def shared_outside(self, gids, chunks):
        """(n,) bool: which of the vertex numbers ``gids`` are held by a chunk not in ``chunks``."""
        p = self.border_pairs
        lo = np.searchsorted(p[:, 0], gids, side="left")
        n = np.searchsorted(p[:, 0], gids, side="right") - lo
        out = np.zeros(len(gids), bool)
        if not n.any():
            return out
        rows = np.repeat(lo, n) + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        outside = ~np.isin(p[rows, 1], np.asarray(sorted(chunks), np.int64))
        out[np.repeat(np.arange(len(gids)), n)[outside]] = True
        return out


def _table(gids, pos, att, mat, faces=None, ids=None):
    """Vertex rows joined by number (the first of each kept), faces re-indexed to them."""
    g = np.concatenate(gids) if gids else np.zeros(0, np.int64)
    keep, first = np.unique(g, return_index=True)
    out = {"gid": keep, "V": np.concatenate(pos)[first] if gids else np.zeros((0, 3)),
           "attrs": np.concatenate(att)[first] if gids else np.zeros((0, 0), np.float32),
           "material": np.concatenate(mat)[first] if gids else np.zeros(0, np.int32)}
    if faces is not None:
        Fg = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        out["F"] = np.searchsorted(keep, Fg).reshape(-1, 3)
        out["ids"] = np.concatenate(ids) if ids else np.zeros(0, np.int64)
    return out


def _concat_rows(rows):
    return _table([r["gid"] for r in rows], [r["V"] for r in rows], [r["attrs"] for r in rows],
                  [r["material"] for r in rows])


def _rows(t, sel):
    return {k: t[k][sel] for k in ("gid", "V", "attrs", "material")}


class StreamedBand:
    """One band of a :class:`ChunkStore`, for :func:`~meshprep.lod.bands._tiles_at_once`: its tiles
    (groups of whole chunks), seam pieces and their join, each job read from the spool when
    it is sent. After :meth:`finish`, ``out`` holds the band's output vertices (numbers,
    positions, attributes, atlas) and its faces index them."""

    def __init__(self, store, b, error, weights, max_faces=TILE_FACES, spool=None):
        self.store, self.b, self.error, self.weights, self.max_faces = store, b, float(error), weights, max_faces
        self.chunks = [c for c, ch in enumerate(store.chunks) if b in ch["bands"]]
        self.spool = spool  # the store shared (ChunkStore.share): jobs are Task, read by the workers
        self.ctx = {}

    # -- tiles --------------------------------------------------------------------------

    def _groups(self):
        """The band's tiles: lists of (chunk, face indices or None)."""
        st = self.store
        counts = np.array([st.chunks[c]["bands"][self.b][0] for c in self.chunks])
        centres = np.array([st.chunks[c]["bands"][self.b][3] for c in self.chunks]).reshape(-1, 3)
        out, stack = [], [np.arange(len(self.chunks))]
        while stack:
            idx = stack.pop()
            if len(idx) == 1 or counts[idx].sum() <= self.max_faces:
                out.append(idx)
                continue
            axis = int(np.argmax(np.ptp(centres[idx], axis=0)))
            order = idx[np.argsort(centres[idx, axis], kind="stable")]
            cum = np.cumsum(counts[order])
            k = int(np.clip(np.searchsorted(cum, cum[-1] / 2), 1, len(order) - 1))
            stack += [order[k:], order[:k]]
        groups = []
        for idx in out:
            if len(idx) == 1 and counts[idx[0]] > self.max_faces:  # a chunk of several tiles
                c = self.chunks[idx[0]]
                d = st.load(c)
                at = d[f"cut{self.b}_at"]
                band = st.band_faces(c, self.b)
                groups += [[(c, band[d[f"cut{self.b}"][at[k]:at[k + 1]]])] for k in range(len(at) - 1)]
            else:
                groups.append([(self.chunks[i], None) for i in sorted(idx.tolist())])
        return groups

    def tiles(self):
        self.phase = "tiles"
        if self.error <= 0:
            return 0, iter(())
        groups = self._groups()
        return len(groups), self._tile_jobs(groups)

    def _tile_jobs(self, groups):
        for k, parts in enumerate(groups):
            if self.spool is not None:  # read and made by the worker
                yield Task(_spooled_tile, self.spool, self.b, parts, self.weights, self.error)
                continue
            job, t = _tile_job(self.store, self.b, parts, self.weights, self.error)
            self.ctx[k] = t
            yield job

    def done(self, k, result):
        if self.phase == "tiles":  # the tile's output: faces by number, its vertices' rows
            if self.spool is not None:
                return result
            H, figures = result
            t = self.ctx.pop(k)
            return t["gid"][H], _rows(t, np.unique(H)), figures
        if self.spool is not None:
            Hg, figures, self.shared[k] = result
            return Hg, figures
        H, figures = result
        gid, self.shared[k] = self.ctx.pop(k)
        return gid[H], figures

    # -- seams --------------------------------------------------------------------------

    def seams(self, results):
        self.phase = "seams"
        st = self.store
        if self.error <= 0:  # the first band: as it is
            t = st.gather([(c, None) for c in self.chunks], self.b)
            self.out, self.G = _rows(t, slice(None)), t["F"]
            self.tile_results = []
            return 0, iter(())
        self.tile_results = [(None, f) for _, _, f in results]
        self.out = _concat_rows([r for _, r, _ in results])
        gid = self.out["gid"]
        self.G = np.searchsorted(gid, np.concatenate([Fg for Fg, _, _ in results])).reshape(-1, 3)
        self.n_tiles = len(results)
        if len(results) < 2:
            return 0, iter(())
        owners = np.concatenate([r["gid"] for _, r, _ in results])
        u, n = np.unique(owners, return_counts=True)
        seam = np.isin(gid, u[n > 1])  # vertices that two tiles' faces share: the tile borders
        near = vertex_rings(self.G, seam, SEAM_RINGS, len(gid))
        zone = near[self.G].any(axis=1)
        self.rest = self.G[~zone]
        Z = self.G[zone]
        self.zone_faces = len(Z)
        OVL = self.out["V"] - st.origin
        # a piece is measured against the input around it: about a tile's faces of input, so
        # a piece holds as many output faces as a tile's input became (at least a twentieth
        # of a tile). Smaller pieces than a tile of output also simplify more: a sample
        # beyond the bound locks vertices in its piece only (medium scene: 610k triangles
        # against 635k with pieces of a tile's output faces, 57 s against 67 s)
        n_in = sum(f["input_faces"] for _, _, f in results)
        per_piece = max(int(self.max_faces * len(self.G) / max(n_in, 1)), self.max_faces // 20, 1)
        self.parts = [Z[idx] for idx in tiles(OVL, Z, per_piece)]
        self.G = np.concatenate([self.rest] + self.parts)  # the faces off the seams, then piece by piece
        self.G_lo, self.G_hi = triangle_boxes(np.ascontiguousarray(OVL, np.float64), self.G, np.zeros(3))
        self.which = np.concatenate([np.full(len(self.rest), -1)] + [np.full(len(p), k)
                                                                      for k, p in enumerate(self.parts)])
        self.boxes = [(OVL[P].reshape(-1, 3).min(axis=0) - 2 * self.error,
                       OVL[P].reshape(-1, 3).max(axis=0) + 2 * self.error) for P in self.parts]
        self.shared = [None] * len(self.parts)
        return len(self.parts), self._seam_jobs()

    def _seam_jobs(self):
        if self.spool is not None:  # the band's output beside the chunks: each worker reads it once
            path = Path(self.spool) / f"band{self.b}.npz"
            np.savez(path, **{f"out_{k}": v for k, v in self.out.items()}, G=self.G, which=self.which,
                     at=np.cumsum([len(self.rest)] + [len(P) for P in self.parts]), weights=self.weights,
                     error=self.error, chunks=np.array(self.chunks, np.int64),
                     boxes=np.array(self.boxes).reshape(-1, 2, 3))
            for k in range(len(self.parts)):
                yield Task(_spooled_seam, self.spool, self.b, k)
            return
        for k in range(len(self.parts)):
            job, gid, shared = _seam_job(self.store, self, k)
            self.ctx[k] = (gid, shared)
            yield job

    # -- the band's faces ---------------------------------------------------------------

    def _check(self, G, shared):
        """The input faces ``shared`` (numbers) measured against the joined faces ``G``, a
        chunk's at a time (read again from the spool, at most a tile's faces together, with
        the output faces around them); returns the numbers of those next to a sample beyond
        the bound."""
        from meshprep.core.certified import CertifiedDistance

        st, e = self.store, self.error
        OVL = self.out["V"] - st.origin
        g_lo, g_hi = triangle_boxes(np.ascontiguousarray(OVL, np.float64), np.ascontiguousarray(G, np.int64),
                                    np.zeros(3))
        og = self.out["gid"]
        starts = np.array([ch["face0"] for ch in st.chunks])
        owner = np.searchsorted(starts, shared, side="right") - 1
        bad = []
        for c in np.unique(owner).tolist():
            local = shared[owner == c] - st.chunks[c]["face0"]
            for at in range(0, len(local), self.max_faces):
                t = st.gather([(c, local[at:at + self.max_faces])], self.b)
                TI = t["V"][t["F"]] - st.origin
                C = G[_overlaps(g_lo, g_hi, TI.min(axis=(0, 1)) - 2 * e, TI.max(axis=(0, 1)) + 2 * e)]
                vg = np.concatenate([t["gid"], og[C].reshape(-1)])
                vp = np.concatenate([t["V"], self.out["V"][C].reshape(-1, 3)]) - st.origin
                keep, first = np.unique(vg, return_index=True)
                m = CertifiedDistance(vp[first], np.searchsorted(keep, t["gid"][t["F"]]), e).measure(
                    np.searchsorted(keep, og[C]), check=0)
                if m.violations:
                    hit = np.isin(t["gid"][t["F"]], keep[m.lock]).any(axis=1)
                    bad.append(t["ids"][hit])
        return np.concatenate(bad) if bad else np.zeros(0, np.int64)

    def finish(self, results):
        if self.error <= 0:
            return self.G, {"triangles_at_target": int(len(self.G)), "in_to_out_m": 0.0, "out_to_in_m": 0.0,
                            "bound_met": True, "certified_area_share": 1.0}
        plan = {"tiles": [None] * self.n_tiles}
        if results is None:
            return self.G, band_figures(plan, self.tile_results)
        og = self.out["gid"]
        new = [np.searchsorted(og, Hg).reshape(-1, 3) for Hg, _ in results]
        u, n = np.unique(np.concatenate(self.shared), return_counts=True)
        shared = u[n > 1]  # the input faces two pieces measured

        def check(G):
            bad = self._check(G, shared)
            return np.array([np.isin(ids, bad).any() for ids in self.shared]) if bad.size else None

        G, cur, back, checks = take_back(self.parts, new, self.rest, check if shared.size else None)
        seam = {"pieces": len(self.parts), "faces_in": int(self.zone_faces),
                "faces_out": int(sum(len(c) for c in cur)),
                "faces_at_target": int(sum(len(self.parts[k]) if back[k] else f["triangles_at_target"]
                                           for k, (_, f) in enumerate(results))),
                "pieces_kept": int(sum(f["kept"] for _, f in results)), "pieces_reverted": int(back.sum()),
                "input_faces_measured": int(sum(f["input_faces"] for _, f in results)),
                "input_faces_checked_again": int(len(shared)), "checks": checks,
                "figures": [f for k, (_, f) in enumerate(results) if not back[k]]}
        self.shared = self.parts = None
        if self.spool is not None:
            (Path(self.spool) / f"band{self.b}.npz").unlink(missing_ok=True)
        return G, band_figures(plan, self.tile_results, seam)


def _tile_job(st, b, parts, weights, error):
    """A tile's :func:`~meshprep.lod.bands.enforce_piece` arguments (``parts``: (chunk, face indices
    or None)) and its rows (:meth:`ChunkStore.gather`)."""
    t = st.gather(parts, b)
    chunks = {c for c, _ in parts}
    fixed = non_manifold_vertices(t["F"], len(t["gid"])) | st.shared_outside(t["gid"], chunks)
    if parts[0][1] is not None:  # one chunk's tile: the chunk's band decides what is non-manifold
        fixed |= np.isin(t["gid"], st.band_non_manifold(parts[0][0], b))
    VL, V32 = _job_arrays(st, t)
    fixed |= _twins(V32, t["attrs"], st.n_uv)
    return (VL, V32, t["F"], t["attrs"], weights, error, fixed), t


def _seam_job(st, band, k):
    """Seam piece ``k`` of ``band`` (a :class:`StreamedBand` after its seams, or the
    :class:`_SeamState` a worker reads): its :func:`~meshprep.lod.bands.enforce_piece` arguments,
    its vertices' numbers, and the numbers of the input faces another piece measures too."""
    e, P = band.error, band.parts[k]
    OVL = band.out["V"] - st.origin
    p_lo, p_hi = band.boxes[k]
    near = [c for c in band.chunks if _overlaps(st.chunks[c]["bands"][band.b][1][None] - st.origin,
                                                st.chunks[c]["bands"][band.b][2][None] - st.origin,
                                                p_lo, p_hi)[0]]
    parts = []
    for c in near:
        idx, lo, hi = st.band_boxes(c, band.b)
        idx = idx[_overlaps(lo, hi, p_lo, p_hi)]
        if len(idx):
            parts.append((c, idx))
    t = st.gather(parts, band.b)
    V = np.ascontiguousarray(t["V"], np.float64)
    centroid, radius = triangle_spheres(V, np.ascontiguousarray(t["F"], np.int64), st.origin)
    sel = within(OVL, P, centroid, 2 * e + radius)
    I_local, ids = t["F"][sel], t["ids"][sel]
    I_g = t["gid"][I_local]
    # the input faces another piece may measure too: kept for the check where pieces meet
    lo, hi = triangle_boxes(V, np.ascontiguousarray(I_local), st.origin)
    other = np.zeros(len(I_g), bool)
    for j, (o_lo, o_hi) in enumerate(band.boxes):
        if j != k and _overlaps(p_lo[None], p_hi[None], o_lo, o_hi)[0]:
            other |= _overlaps(lo, hi, o_lo, o_hi)
    shared = np.sort(ids[other])  # numbers only: 8 bytes a face, read again to check
    if len(lo):
        i_lo, i_hi = lo.min(axis=0) - 2 * e, hi.max(axis=0) + 2 * e
        C = band.G[(band.which != k) & _overlaps(band.G_lo, band.G_hi, i_lo, i_hi)]
    else:
        C = band.G[:0]
    og = band.out["gid"]
    rows = [_rows(band.out, np.unique(np.concatenate([P.reshape(-1), C.reshape(-1)]))), _rows(t, slice(None))]
    job = _concat_rows(rows)
    local = [np.searchsorted(job["gid"], x).reshape(-1, 3) for x in (og[P], I_g, og[C])]
    nm = t["gid"][non_manifold_vertices(I_local, len(t["gid"]))]  # the input's, around the piece
    fixed = np.isin(job["gid"], nm)
    VL, V32 = _job_arrays(st, job)
    fixed |= _twins(V32, job["attrs"], st.n_uv)
    return (VL, V32, local[0], job["attrs"], band.weights, e, fixed, local[1], local[2]), job["gid"], shared


def _job_arrays(st, t):
    VL = t["V"] - st.origin
    V32 = np.ascontiguousarray(VL - 0.5 * (VL.min(axis=0) + VL.max(axis=0)), np.float32)  # float32 near 0
    return VL, V32


class _SeamState:
    """A band's output after its tiles, as a worker reads it from the spool (what
    :func:`_seam_job` takes of a :class:`StreamedBand`)."""

    def __init__(self, path, b):
        with np.load(path) as z:
            self.out = {k[4:]: z[k] for k in z.files if k.startswith("out_")}
            self.G, self.which, at = z["G"], z["which"], z["at"]
            self.weights, self.error = z["weights"], float(z["error"])
            self.chunks = z["chunks"].tolist()
            self.boxes = [(x[0], x[1]) for x in z["boxes"]]
        self.b = b
        self.parts = [self.G[at[k]:at[k + 1]] for k in range(len(at) - 1)]
        self.G_lo, self.G_hi = triangle_boxes(np.ascontiguousarray(self.out["V"], np.float64),
                                              np.ascontiguousarray(self.G, np.int64),
                                              _store_at(str(Path(path).parent)).origin)


#: what a worker process has read back: the store of a spool, the last bands' output
_STORES, _SEAMS = {}, OrderedDict()


def _store_at(spool):
    """The :class:`ChunkStore` of the spool folder ``spool``, as :meth:`ChunkStore.share` left it."""
    st = _STORES.get(spool)
    if st is None:
        _STORES.clear()
        _SEAMS.clear()
        with open(Path(spool) / "store.pkl", "rb") as f:
            st = _STORES[spool] = pickle.load(f)
    return st


def _spooled_tile(spool, b, parts, weights, error):
    """A tile read, enforced and answered on a worker: (faces by number, its vertices' rows, figures)."""
    job, t = _tile_job(_store_at(spool), b, parts, weights, error)
    H, figures = enforce_piece(*job)
    return t["gid"][H], _rows(t, np.unique(H)), figures


def _spooled_seam(spool, b, k):
    """A seam piece read, enforced and answered on a worker: (faces by number, figures, the
    input faces another piece measures too)."""
    st = _store_at(spool)
    band = _SEAMS.get(b)
    if band is None:
        band = _SEAMS[b] = _SeamState(Path(spool) / f"band{b}.npz", b)
        while len(_SEAMS) > 2:  # two bands' seams may run at once
            _SEAMS.popitem(last=False)
    _SEAMS.move_to_end(b)
    job, gid, shared = _seam_job(st, band, k)
    H, figures = enforce_piece(*job)
    return gid[H], figures, shared


@contextlib.contextmanager
def worker_processes(threads):
    """``threads`` worker processes (:func:`~meshprep.lod.bands.tile_processes`) for
    :func:`read_model` and :func:`lod_streamed` to share — the same processes read the chunks,
    then simplify the tiles —, stopped on leaving; None for one thread (this process)."""
    workers = tile_processes(threads) if threads > 1 else None
    try:
        yield workers
    finally:
        if workers is not None:
            workers.close()


def read_model(box, scan, filler=None, ground=None, first_band=10.0, max_faces=TILE_FACES, workdir=None,
               progress=None, check_scan=None, cache_tiles=CACHED_TILES, workers=None):
    """A :class:`ChunkStore` of the scan's chunks (an iterable of Mesh, read one at a time,
    ``progress()`` after each), the filler and the ground (Mesh or None). ``check_scan``:
    called with the scan's box (2, 3) once it is read (e.g. the manifest's units check).
    ``workers`` (:func:`~meshprep.lod.bands.tile_processes`, the ones :func:`lod_streamed` is then
    given): the chunks are read on them (:meth:`ChunkStore.add`); the same store."""
    store = ChunkStore(box, first_band, max_faces, workdir, cache_tiles)
    try:
        store.add("scan", scan if progress is None else _ticking(scan, progress), workers)
        if check_scan is not None and 0 in store.part_bounds:
            check_scan(np.array(store.part_bounds[0]))
        if filler is not None:
            store.add_mesh("filler", filler, workers)
        if ground is not None:
            store.add_mesh("ground", ground, workers)
        return store.finish()
    except BaseException:
        store.close()
        raise


def _ticking(meshes, progress):
    for m in meshes:
        yield m
        if progress is not None:
            progress()


def lod_streamed(store, windows, pixel_error=1.0, threads=None, tasks=None, name="scene", workers=None,
                 numbers=False):
    """Enforced banded lod of the model in ``store`` (:class:`ChunkStore`, finished), a tile at
    a time. Returns ``(mesh, part, band, report)``: the part of each output face (an index
    into ``store.parts``) and the band it was simplified in; the report as
    :func:`meshprep.lod.model.lod` writes it (``stream`` adds what was read and spooled) with the
    new boundary edges (by vertex number: the input's are known from the reading).
    ``workers``: worker processes to use (those that read the chunks, :func:`read_model`),
    left running; default: ``threads`` of them started here. ``tasks``: a
    :class:`meshprep.lod.tasks.PieceTasks` — the tiles as a cluster's tasks instead (the same
    result). ``numbers``: also return each output vertex's number in the store (sorted; the
    first copy's, :meth:`ChunkStore.canonical`)."""
    from meshprep.core.rays import resolve_threads

    t0 = time.perf_counter()
    box = store.box
    theta = pixel_angle(box, windows)
    limits = store.limits
    uv_step = UV_TEXELS / max((max(t.size) for t in store.textures), default=1) if store.textured else 1.0
    n_uv = 2 if store.textured else 0
    threads = resolve_threads(threads)
    runner = tasks
    if tasks is not None:
        on = tasks
    elif workers is not None:  # the caller's worker processes (read_model's), left running
        on = workers
    else:
        on = tile_processes(threads) if threads > 1 else here()
    # worker processes on this machine read their tiles and seam pieces from the spool
    # themselves, at the same time, instead of this process making every job in turn (medium
    # scene, two workers: this process's CPU 19.5 s -> 8.4 s, the same wall time on two cores,
    # where the work was already CPU-bound; with more workers, jobs made one at a time here
    # would keep them waiting)
    spool = store.share() if getattr(on, "takes_tasks", False) else None
    entries, work, counts = {}, [], {}
    for ch in store.chunks:
        for b, (n, *_) in ch["bands"].items():
            counts[b] = counts.get(b, 0) + n
    for b in sorted(counts):
        error = pixel_error * theta * limits[b]
        weights = np.array([error / 0.05] * 3 + [error / 0.25] * 3 + [error / uv_step] * n_uv, np.float32)
        entries[b] = {"band": b, "distance_m": [float(limits[b]), float(limits[b + 1])],
                      "target_error_m": float(error), "triangles_in": int(counts[b])}
        work.append((b, lambda b=b, e=error, w=weights: StreamedBand(store, b, e, w, store.max_faces, spool)))
    work.sort(key=lambda j: -counts[j[0]])
    t_simplify = time.perf_counter()
    try:
        done = _tiles_at_once(work, on)
    finally:
        if tasks is None and workers is None and threads > 1:
            on.close()
    t_simplify = time.perf_counter() - t_simplify
    rows, faces, bands, face_band = [], [], [], []
    for b in sorted(done):
        band, (G, figures) = done[b]
        entry = entries[b]
        entry.update(figures)
        rows.append(band.out)
        faces.append(band.out["gid"][G])
        face_band.append(np.full(len(G), b))
        bands.append(entry)
    out = _concat_rows(rows)
    Fg = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
    F = np.searchsorted(out["gid"], Fg).reshape(-1, 3)
    albedo = out["attrs"][:, :3] if store.any_albedo else None
    tex = {}
    if store.any_uv:
        uv = out["attrs"][:, 6:8] if store.textured else np.zeros((len(out["gid"]), 2), np.float32)
        tex = {"uv": uv, "material": out["material"], "textures": store.textures}
    mesh = Mesh(out["V"], F, albedo, f"{name} (lod)", **tex)
    starts = np.array([p[1] for p in store.parts])
    part = np.searchsorted(starts, Fg[:, 0], side="right") - 1 if len(Fg) else np.zeros(0, int)
    hausdorff_in_pixels(bands, theta)
    edges = boundary_edges(Fg) if len(Fg) else np.zeros((0, 2), np.int64)
    report = {"stage": "lod", "enforced": True, "input_triangles": int(store.n_faces),
              "output_triangles": int(len(F)),
              "triangles_at_target": int(sum(b.get("triangles_at_target", b["triangles_out"]) for b in bands)),
              "pixel_error": float(pixel_error), "budget": None, "pixel_angle_rad": float(theta),
              "threads": threads, "bands": bands, "simplify_seconds": round(t_simplify, 3),
              "new_boundary_edges": int((~_rows_in(edges, store.boundary)).sum()),
              "stream": {"chunks": len(store.chunks), "spool_bytes": int(store.spool_bytes),
                         "read_seconds": round(store.read_seconds, 3), "chunks_read_back": int(store.loads)},
              "seconds": round(time.perf_counter() - t0, 3)}
    if runner is not None:
        report["cluster"] = runner.report()
    out_band = np.concatenate(face_band) if face_band else np.zeros(0, int)
    if numbers:
        return mesh, part, out_band, report, out["gid"]
    return mesh, part, out_band, report
