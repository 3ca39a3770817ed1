"""Compiled (numba, GIL-free) loops around Embree calls for visibility sampling: they build
rays through the windows and reduce the hits, so that a thread spends its time in Embree and
not in numpy temporaries. Every kernel is deterministic for its inputs (the random ones
draw from a splitmix64 stream started at their ``seed`` argument).

Windows are passed as a (n_windows, 12) float64 array: origin, u, v and the unit normal
pointing into the room, in the local frame (see :mod:`meshprep.cull`).
"""

import numba as nb
import numpy as np

jit = nb.njit(nogil=True, cache=True)


def window_table(frames):
    """(n, 12) float64 rows origin, u, v, normal for a list of windows (:class:`meshprep.room.Window`)."""
    return np.array([np.concatenate([w.origin, w.u, w.v, w.normal]) for w in frames], np.float64).reshape(-1, 12)


@jit
def _state(seed):
    state = np.empty(1, np.uint64)
    state[0] = np.uint64(seed)
    return state


@jit
def _rand(state):
    """A uniform float64 in [0, 1) from a splitmix64 stream (Steele, Lea & Flood 2014):
    fast, and the same for a seed on every thread and platform."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@jit
def _rand2(state):
    """Two uniform floats in [0, 1) from one splitmix64 draw (32 bits each: fine enough
    for positions in a room, and half the work)."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(32)) * (1.0 / 4294967296.0), (z & np.uint64(0xFFFFFFFF)) * (1.0 / 4294967296.0)


@jit
def _eye_through(state, px, py, pz, W, box_min, box_size):
    """A random eye in the box that sees the point p through a random point w of a random
    window: the line from p through w, continued into the room, cut by the box, and a
    uniform point of that cut. Returns (ok, ex, ey, ez, wx, wy, wz); ok is False when the
    line misses the box or p is not beyond the window. Every ray it gives passes a window,
    so no random eye is drawn in vain."""
    k = min(int(_rand(state) * W.shape[0]), W.shape[0] - 1)
    a, b = _rand2(state)
    wx = W[k, 0] + a * W[k, 3] + b * W[k, 6]
    wy = W[k, 1] + a * W[k, 4] + b * W[k, 7]
    wz = W[k, 2] + a * W[k, 5] + b * W[k, 8]
    rx, ry, rz = wx - px, wy - py, wz - pz  # from p toward the window, on into the room
    if rx * W[k, 9] + ry * W[k, 10] + rz * W[k, 11] <= 0.0:
        return False, 0.0, 0.0, 0.0, wx, wy, wz
    s0, s1 = 0.0, 1e300
    for axis in range(3):
        w_i = wx if axis == 0 else (wy if axis == 1 else wz)
        r_i = rx if axis == 0 else (ry if axis == 1 else rz)
        lo, hi = box_min[axis], box_min[axis] + box_size[axis]
        if abs(r_i) < 1e-300:
            if w_i < lo or w_i > hi:
                return False, 0.0, 0.0, 0.0, wx, wy, wz
            continue
        t1, t2 = (lo - w_i) / r_i, (hi - w_i) / r_i
        if t1 > t2:
            t1, t2 = t2, t1
        s0 = max(s0, t1)
        s1 = min(s1, t2)
    if s0 >= s1:
        return False, 0.0, 0.0, 0.0, wx, wy, wz
    u = s0 + _rand(state) * (s1 - s0)
    return True, wx + u * rx, wy + u * ry, wz + u * rz, wx, wy, wz


@jit
def _crossing(ex, ey, ez, px, py, pz, W):
    """Where the segment eye→target first crosses a window rectangle (from the room side):
    returns (s, qx, qy, qz) with s in (0, 1], or s = 2.0 when it crosses none."""
    dx, dy, dz = px - ex, py - ey, pz - ez
    best = 2.0
    qx = qy = qz = 0.0
    for k in range(W.shape[0]):
        nx, ny, nz = W[k, 9], W[k, 10], W[k, 11]
        denom = dx * nx + dy * ny + dz * nz
        num = (W[k, 0] - ex) * nx + (W[k, 1] - ey) * ny + (W[k, 2] - ez) * nz
        if denom >= 0.0 or num >= 0.0:
            continue
        s = num / denom
        if s <= 0.0 or s > 1.0 or s >= best:
            continue
        x, y, z = ex + s * dx - W[k, 0], ey + s * dy - W[k, 1], ez + s * dz - W[k, 2]
        uu = W[k, 3] * W[k, 3] + W[k, 4] * W[k, 4] + W[k, 5] * W[k, 5]
        vv = W[k, 6] * W[k, 6] + W[k, 7] * W[k, 7] + W[k, 8] * W[k, 8]
        a = (x * W[k, 3] + y * W[k, 4] + z * W[k, 5]) / uu
        b = (x * W[k, 6] + y * W[k, 7] + z * W[k, 8]) / vv
        if a < 0.0 or a > 1.0 or b < 0.0 or b > 1.0:
            continue
        best = s
        qx, qy, qz = ex + s * dx, ey + s * dy, ez + s * dz
    return best, qx, qy, qz


@jit
def _emit(ex, ey, ez, qx, qy, qz, eps, m, O, D, E):
    """Append the ray from window point q away from eye e (origin backed off by eps)."""
    dx, dy, dz = qx - ex, qy - ey, qz - ez
    L = np.sqrt(dx * dx + dy * dy + dz * dz)
    if L <= 0.0:
        return m
    inv = 1.0 / L
    dx, dy, dz = dx * inv, dy * inv, dz * inv
    O[m, 0], O[m, 1], O[m, 2] = qx - eps * dx, qy - eps * dy, qz - eps * dz
    D[m, 0], D[m, 1], D[m, 2] = dx, dy, dz
    E[m, 0], E[m, 1], E[m, 2] = ex, ey, ez
    return m + 1


@jit
def _emit_from(qx, qy, qz, px, py, pz, W, eps, m, O, D, E):
    """Append the ray from eye q toward p where it crosses a window (nothing if none)."""
    s, wx, wy, wz = _crossing(qx, qy, qz, px, py, pz, W)
    if s <= 1.0:
        m = _emit(qx, qy, qz, wx, wy, wz, eps, m, O, D, E)
    return m


@jit
def _emit_random_eye(state, px, py, pz, W, box_min, box_size, eps, m, O, D, E):
    """Append a ray toward p from a random eye that sees it through a window
    (:func:`_eye_through`)."""
    ok, qx, qy, qz, wx, wy, wz = _eye_through(state, px, py, pz, W, box_min, box_size)
    if ok:
        m = _emit(qx, qy, qz, wx, wy, wz, eps, m, O, D, E)
    return m


@jit
def _emit_window_point(ex, ey, ez, s, t, W, wi, eps, tol, m, O, D, E):
    """Append the ray from eye e through point (s, t) of window ``wi`` (none from an eye in
    or behind the window's plane)."""
    qx = W[wi, 0] + s * W[wi, 3] + t * W[wi, 6]
    qy = W[wi, 1] + s * W[wi, 4] + t * W[wi, 7]
    qz = W[wi, 2] + s * W[wi, 5] + t * W[wi, 8]
    if (qx - ex) * W[wi, 9] + (qy - ey) * W[wi, 10] + (qz - ez) * W[wi, 11] >= -tol:
        return m
    return _emit(ex, ey, ez, qx, qy, qz, eps, m, O, D, E)


#: window cells per side of the stratified random phase (64 box cells x 64 x 64 = one batch)
STRATA = 64


@jit
def random_window_rays(seed, n, box_min, box_size, W, wi, eps, tol, O, D, E):
    """``n`` rays from uniform eyes in the box through uniform points of window ``wi``.
    A full batch (n = 64 x STRATA²) is stratified: 4 x 4 x 4 cells of the box times
    STRATA x STRATA cells of the window, one jittered sample per pair, the window cells
    walked in a serpentine under each box cell (so that consecutive rays are close: Embree
    and the hit counters see coherent rays); a smaller one is plain uniform. Fills O
    (origins), D (unit directions), E (eyes), float32 (n, 3); returns the count kept."""
    state = _state(seed)
    m = 0
    g = STRATA
    if n < 64 * g * g:
        for _ in range(n):
            r0, r1 = _rand2(state)
            r2, s = _rand2(state)
            t, _unused = _rand2(state)
            m = _emit_window_point(box_min[0] + r0 * box_size[0], box_min[1] + r1 * box_size[1],
                                   box_min[2] + r2 * box_size[2], s, t, W, wi, eps, tol, m, O, D, E)
        return m
    for cell in range(64):
        ix, iy, iz = cell & 3, (cell >> 2) & 3, cell >> 4
        for row in range(g):
            for c in range(g):
                col = g - 1 - c if row & 1 else c
                a0, a1 = _rand2(state)
                a2, a3 = _rand2(state)
                a4, _unused = _rand2(state)
                m = _emit_window_point(box_min[0] + (ix + a0) * 0.25 * box_size[0],
                                       box_min[1] + (iy + a1) * 0.25 * box_size[1],
                                       box_min[2] + (iz + a2) * 0.25 * box_size[2],
                                       (col + a3) * (1.0 / g), (row + a4) * (1.0 / g), W, wi, eps, tol, m, O, D, E)
    return m


@jit
def pixel_rays(grid, eye, eps, O, D):
    """Rays from ``eye`` through every point of ``grid`` (n, 3) (pixel centres on a
    window), origins backed off by eps; float32 outputs."""
    for i in range(grid.shape[0]):
        dx, dy, dz = grid[i, 0] - eye[0], grid[i, 1] - eye[1], grid[i, 2] - eye[2]
        inv = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx * inv, dy * inv, dz * inv
        O[i, 0], O[i, 1], O[i, 2] = grid[i, 0] - eps * dx, grid[i, 1] - eps * dy, grid[i, 2] - eps * dz
        D[i, 0], D[i, 1], D[i, 2] = dx, dy, dz


@jit
def adaptive_rays(seed, faces, V, F, eye_f, neighbours, normals, visible, box_min, box_size, corners, W,
                  abs_rays, abs_finder, edge_points, edge_random_eyes, eps, O, D, E):
    """Rays around each face in ``faces`` (see ``VisibilitySampler.adaptive_phase``):
    ``abs_rays`` toward random points of the face enlarged up to twofold about its centroid
    (the first ``abs_finder`` from the eye that found it, the rest from random eyes that see
    the point through a random window point: :func:`_eye_through`); and past each
    silhouette-candidate edge, ``edge_points`` points just outside it seen from the finder's
    eye, the 8 box corners and ``edge_random_eyes`` such random eyes. Rays that pass through
    no window are dropped; returns the count kept."""
    state = _state(seed)
    m = 0
    for idx in range(faces.shape[0]):
        f = faces[idx]
        a0, a1, a2 = F[f, 0], F[f, 1], F[f, 2]
        ex, ey, ez = np.float64(eye_f[f, 0]), np.float64(eye_f[f, 1]), np.float64(eye_f[f, 2])
        cx = (V[a0, 0] + V[a1, 0] + V[a2, 0]) / 3.0
        cy = (V[a0, 1] + V[a1, 1] + V[a2, 1]) / 3.0
        cz = (V[a0, 2] + V[a1, 2] + V[a2, 2]) / 3.0
        for r in range(abs_rays):
            u, v = _rand(state), _rand(state)
            if u + v > 1.0:
                u, v = 1.0 - u, 1.0 - v
            sc = 2.0 * _rand(state)
            px = cx + sc * (V[a0, 0] + u * (V[a1, 0] - V[a0, 0]) + v * (V[a2, 0] - V[a0, 0]) - cx)
            py = cy + sc * (V[a0, 1] + u * (V[a1, 1] - V[a0, 1]) + v * (V[a2, 1] - V[a0, 1]) - cy)
            pz = cz + sc * (V[a0, 2] + u * (V[a1, 2] - V[a0, 2]) + v * (V[a2, 2] - V[a0, 2]) - cz)
            if r < abs_finder:
                m = _emit_from(ex, ey, ez, px, py, pz, W, eps, m, O, D, E)
            else:
                m = _emit_random_eye(state, px, py, pz, W, box_min, box_size, eps, m, O, D, E)
        nfx, nfy, nfz = normals[f, 0], normals[f, 1], normals[f, 2]
        for k in range(3):
            ia, ib, io = F[f, k], F[f, (k + 1) % 3], F[f, (k + 2) % 3]
            g = neighbours[f, k]
            cand = g < 0
            if not cand:
                cand = not visible[g]
            if not cand:
                # the neighbour turns its back on a corner that sees this face's front
                gx0, gy0, gz0 = V[F[g, 0], 0], V[F[g, 0], 1], V[F[g, 0], 2]
                for c in range(8):
                    sf = ((corners[c, 0] - V[a0, 0]) * nfx + (corners[c, 1] - V[a0, 1]) * nfy
                          + (corners[c, 2] - V[a0, 2]) * nfz)
                    sg = ((corners[c, 0] - gx0) * normals[g, 0] + (corners[c, 1] - gy0) * normals[g, 1]
                          + (corners[c, 2] - gz0) * normals[g, 2])
                    if sf > 0.0 and sg <= 0.0:
                        cand = True
                        break
            if not cand:
                continue
            edx, edy, edz = V[ib, 0] - V[ia, 0], V[ib, 1] - V[ia, 1], V[ib, 2] - V[ia, 2]
            L = np.sqrt(edx * edx + edy * edy + edz * edz)
            # outward in the face's plane: edge × normal, turned away from the opposite corner
            ox, oy, oz = edy * nfz - edz * nfy, edz * nfx - edx * nfz, edx * nfy - edy * nfx
            if ox * (V[io, 0] - V[ia, 0]) + oy * (V[io, 1] - V[ia, 1]) + oz * (V[io, 2] - V[ia, 2]) > 0.0:
                ox, oy, oz = -ox, -oy, -oz
            ol = np.sqrt(ox * ox + oy * oy + oz * oz)
            if ol <= 0.0 or L <= 0.0:
                continue
            ox, oy, oz = ox / ol, oy / ol, oz / ol
            for _ in range(edge_points):
                t = _rand(state)
                delta = L * 10.0 ** (-3.0 + 2.5 * _rand(state))
                px = V[ia, 0] + t * edx + delta * ox
                py = V[ia, 1] + t * edy + delta * oy
                pz = V[ia, 2] + t * edz + delta * oz
                m = _emit_from(ex, ey, ez, px, py, pz, W, eps, m, O, D, E)
                for c in range(8):
                    m = _emit_from(corners[c, 0], corners[c, 1], corners[c, 2], px, py, pz, W, eps, m, O, D, E)
                for _j in range(edge_random_eyes):
                    m = _emit_random_eye(state, px, py, pz, W, box_min, box_size, eps, m, O, D, E)
    return m


@jit
def _is_back(i, p, D, facing, normals):
    """Whether ray i meets face p from behind: decided by the face's class (0 every box
    point sees its front, 2 none does) or, for faces whose plane cuts the box, by the sign
    of d·n."""
    c = facing[p]
    if c == 0:
        return False
    if c == 2:
        return True
    return D[i, 0] * normals[p, 0] + D[i, 1] * normals[p, 1] + D[i, 2] * normals[p, 2] > 0.0


@jit
def reduce_hits(prim, ray_ids, D, word, normals, n_model, known, new_face, new_ray, touched, back_out):
    """Sort each ray's hit (rays from eyes in the box) into: a front hit on a model face,
    a hit from behind (listed in ``back_out``, to be sent on), or nothing.

    ``word`` is this thread's int32 per face: bits 0-1 the facing class
    (:func:`meshprep.cull.facing_classes`), bit 2 "seen in this batch", bits 3-31 the
    count of front hits — one memory access per hit. The first hit in the batch on a face
    not ``known`` is listed in (``new_face``, ``new_ray``); every face first seen in the
    batch goes to ``touched`` (the caller clears bit 2 there). Returns (listed, touched,
    back hits)."""
    k = 0
    nt = 0
    nb_ = 0
    for i in range(prim.shape[0]):
        p = prim[i]
        if p < 0:
            continue
        v = word[p]
        c = v & 3
        if c == 2 or (c == 1 and D[i, 0] * normals[p, 0] + D[i, 1] * normals[p, 1] + D[i, 2] * normals[p, 2] > 0.0):
            back_out[nb_] = i
            nb_ += 1
            continue
        if p >= n_model:
            continue
        if (v & 4) == 0:
            word[p] = v + 12
            touched[nt] = p
            nt += 1
            if not known[p]:
                new_face[k] = p
                new_ray[k] = ray_ids[i]
                k += 1
        else:
            word[p] = v + 8
    return k, nt, nb_


@jit
def clear_seen(word, touched, n):
    for j in range(n):
        word[touched[j]] &= ~np.int32(4)


@jit
def advance(O, D, prim, idx, normals, corner, extent, O_out, D_out):
    """For rays ``idx`` that met face ``prim`` from behind: new origins just past that
    face's plane along the same direction."""
    for j in range(idx.shape[0]):
        i = idx[j]
        p = prim[i]
        dx, dy, dz = np.float64(D[i, 0]), np.float64(D[i, 1]), np.float64(D[i, 2])
        ox, oy, oz = np.float64(O[i, 0]), np.float64(O[i, 1]), np.float64(O[i, 2])
        dn = dx * normals[p, 0] + dy * normals[p, 1] + dz * normals[p, 2]
        t = ((corner[p, 0] - ox) * normals[p, 0] + (corner[p, 1] - oy) * normals[p, 1]
             + (corner[p, 2] - oz) * normals[p, 2]) / dn
        t = max(t, 0.0)
        step = t + 1e-6 * extent + 1e-5 * t
        O_out[j, 0], O_out[j, 1], O_out[j, 2] = ox + step * dx, oy + step * dy, oz + step * dz
        D_out[j, 0], D_out[j, 1], D_out[j, 2] = D[i, 0], D[i, 1], D[i, 2]


@jit
def view_counts(prim, D, facing, normals, n_model, masks, missing, back_out):
    """Validation: for each front hit on a model face, +1 covered and +1 ``missing[k]``
    for each mask k that removed the face; back hits are listed. Returns (covered, back)."""
    covered = 0
    nb_ = 0
    for i in range(prim.shape[0]):
        p = prim[i]
        if p < 0:
            continue
        if _is_back(i, p, D, facing, normals):
            back_out[nb_] = i
            nb_ += 1
            continue
        if p >= n_model:
            continue
        covered += 1
        for k in range(masks.shape[0]):
            if not masks[k, p]:
                missing[k] += 1
    return covered, nb_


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
