"""Cut a mesh into chunks on a regular voxel grid, the way large scans are stored."""

import numpy as np


def voxel_chunks(mesh, size, origin=None):
    """Partition the faces of ``mesh`` by the voxel holding each face's centroid.

    Parameters
    ----------
    mesh : Mesh
    size : float [m] — voxel edge
    origin : (3,) float64 [m] — grid origin; the mesh's min corner if None

    Returns
    -------
    list of (key, chunk, face_src): ``key`` (i, j, k) voxel index, ``chunk`` a Mesh with only
    the vertices it uses (border vertices are duplicated between chunks, as in chunked scan
    files), ``face_src`` (n_chunk_faces,) int64 indices of its faces in ``mesh``. Every face
    is in exactly one chunk. Sorted by key.
    """
    return list(iter_voxel_chunks(mesh, size, origin))


def _unique_cells(cell):
    """``np.unique(cell, axis=0, return_inverse=True)`` of voxel indices (n, 3) int64, through
    one int64 key a row (the rows' order: lexicographic), much faster than sorting rows."""
    if not len(cell):
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    lo = cell.min(axis=0)
    if (lo < -2**40).any() or (cell.max(axis=0) > 2**40).any():  # a centroid not finite, or far out
        keys, inverse = np.unique(cell, axis=0, return_inverse=True)
        return keys, inverse.reshape(-1)
    c = cell - lo
    dims = c.max(axis=0) + 1
    if float(dims[0]) * float(dims[1]) * float(dims[2]) >= 2.0**62:  # too many cells for one key
        keys, inverse = np.unique(cell, axis=0, return_inverse=True)
        return keys, inverse.reshape(-1)
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    u, inverse = np.unique(key, return_inverse=True)
    rows = np.stack([u // (dims[1] * dims[2]), (u // dims[2]) % dims[1], u % dims[2]], axis=1) + lo
    return rows, inverse.reshape(-1)


def iter_voxel_chunks(mesh, size, origin=None):
    """:func:`voxel_chunks` one chunk at a time (a chunk is made when it is asked for)."""
    if size <= 0:
        raise ValueError(f"size must be > 0 [m], got {size}")
    origin = mesh.bounds()[0] if origin is None else np.asarray(origin, float)
    cell = np.floor((mesh.triangles().mean(axis=1) - origin) / size).astype(np.int64)  # (n_faces, 3)
    keys, inverse = _unique_cells(cell)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(keys) + 1))
    for c, key in enumerate(keys):
        faces = order[bounds[c]:bounds[c + 1]]
        mask = np.zeros(mesh.n_faces, bool)
        mask[faces] = True
        sub, face_src, _ = mesh.submesh(mask, name=f"{mesh.name}[{tuple(int(k) for k in key)}]")
        yield tuple(int(k) for k in key), sub, face_src
