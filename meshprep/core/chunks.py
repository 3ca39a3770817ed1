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


def iter_voxel_chunks(mesh, size, origin=None):
    """:func:`voxel_chunks` one chunk at a time (a chunk is made when it is asked for)."""
    if size <= 0:
        raise ValueError(f"size must be > 0 [m], got {size}")
    origin = mesh.bounds()[0] if origin is None else np.asarray(origin, float)
    cell = np.floor((mesh.triangles().mean(axis=1) - origin) / size).astype(np.int64)  # (n_faces, 3)
    keys, inverse = np.unique(cell, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(keys) + 1))
    for c, key in enumerate(keys):
        faces = order[bounds[c]:bounds[c + 1]]
        mask = np.zeros(mesh.n_faces, bool)
        mask[faces] = True
        sub, face_src, _ = mesh.submesh(mask, name=f"{mesh.name}[{tuple(int(k) for k in key)}]")
        yield tuple(int(k) for k in key), sub, face_src
