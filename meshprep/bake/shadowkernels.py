"""Compiled (numba, GIL-free) loops of the shadow rays: build a task's rays toward the sun
and write back its bits, so that a worker thread spends its time in Embree (see
:mod:`meshprep.bake.shadows`). Compiled as :mod:`meshprep.infra.compiled`
says."""

from meshprep.infra.compiled import jit


@jit
def sun_rays(base, normals, l, start, stop, O, D, idx):
    """Shadow rays of vertices start..stop-1 toward the sun direction ``l``: origins
    ``base`` (offset vertices, float32, Embree's frame), skipping vertices whose normal
    faces away (n·l <= 0). Fills O, D, idx (the vertex of each ray); returns the count."""
    m = 0
    lx, ly, lz = l[0], l[1], l[2]
    for v in range(start, stop):
        if normals[v, 0] * lx + normals[v, 1] * ly + normals[v, 2] * lz > 0.0:
            O[m, 0], O[m, 1], O[m, 2] = base[v, 0], base[v, 1], base[v, 2]
            D[m, 0], D[m, 1], D[m, 2] = lx, ly, lz
            idx[m] = v
            m += 1
    return m


@jit
def scatter_lit(row, idx, result, m):
    """row[idx[k]] = the ray was free (Embree's OCCLUDED query gives -1 for a free ray)."""
    for k in range(m):
        row[idx[k]] = result[k] == -1
