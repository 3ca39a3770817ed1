"""Compiled loops around Embree calls for visibility sampling (:mod:`meshprep.infra.compiled`
says how they are compiled): they build rays through the windows and reduce the hits.
Every kernel is deterministic for its inputs (the random ones draw from a splitmix64
stream started at their ``seed`` argument).

Windows are passed as a (n_windows, 14) float64 array: origin, u, v, the unit normal
pointing into the room, 1/|u|² and 1/|v|², in the local frame (see :mod:`meshprep.cull`).
"""

import numpy as np

from meshprep.core.tolerance import ADVANCE, EXACT
from meshprep.infra.compiled import helper, jit

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
LN10 = float(np.log(10.0))
#: window cells per side of the stratified random phase (64 box cells x 64 x 64 = one batch)
STRATA = 64


def window_table(frames):
    """(n, 14) float64 rows origin, u, v, normal, 1/|u|², 1/|v|² for a list of windows
    (:class:`meshprep.core.room.Window`)."""
    rows = [np.concatenate([w.origin, w.u, w.v, w.normal, [1.0 / (w.u @ w.u), 1.0 / (w.v @ w.v)]]) for w in frames]
    return np.array(rows, np.float64).reshape(-1, 14)


# -- random numbers: splitmix64 (Steele, Lea & Flood 2014), the state a uint64 scalar ----------
# fast, the same for a seed on every thread and platform, and counter-based: draw k of a
# stream seeded s is _mix(s + k * GOLDEN), so a loop can compute its draws independently


@helper
def _mix(z):
    """splitmix64's output function."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@helper
def _draw(z):
    """Advance the state: (new state, 64 random bits)."""
    z = z + GOLDEN
    return z, _mix(z)


@helper
def _unit(x):
    """A uniform float64 in [0, 1) from 53 of the bits."""
    return (x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@helper
def _halves(x):
    """Two uniform floats in [0, 1) from 32 bits each."""
    return (x >> np.uint64(32)) * (1.0 / 4294967296.0), (x & np.uint64(0xFFFFFFFF)) * (1.0 / 4294967296.0)


@helper
def _thirds(x):
    """Three uniform floats in [0, 1) from 21 bits each (steps of 5e-7 of a face or a room,
    far below anything a ray resolves)."""
    k = 1.0 / 2097152.0
    m = np.uint64(0x1FFFFF)
    return (x >> np.uint64(43)) * k, ((x >> np.uint64(22)) & m) * k, ((x >> np.uint64(1)) & m) * k


@helper
def _box_cut(px, py, pz, qx, qy, qz, bx0, by0, bz0, bx1, by1, bz1):
    """Where the line from p through q, continued past q, runs inside the box: (s0, s1) for
    the points q + s (q - p); empty unless s0 < s1 (also when a NaN arises: a zero
    component with q on a slab face)."""
    rx, ry, rz = qx - px, qy - py, qz - pz
    ix, iy, iz = 1.0 / rx, 1.0 / ry, 1.0 / rz
    t1, t2 = (bx0 - qx) * ix, (bx1 - qx) * ix
    s0, s1 = max(min(t1, t2), 0.0), max(t1, t2)
    t1, t2 = (by0 - qy) * iy, (by1 - qy) * iy
    s0, s1 = max(s0, min(t1, t2)), min(s1, max(t1, t2))
    t1, t2 = (bz0 - qz) * iz, (bz1 - qz) * iz
    return max(s0, min(t1, t2)), min(s1, max(t1, t2))


@helper
def _face_point(x, cx, cy, cz, x0, y0, z0, e1x, e1y, e1z, e2x, e2y, e2z):
    """A uniform point (from the 64 random bits x) of the triangle x0 + u e1 + v e2 scaled
    about its centroid c by a uniform factor in [0, 2)."""
    u, v, sc = _thirds(x)
    flip = u + v > 1.0  # fold the unit square onto the triangle
    u, v = (1.0 - u if flip else u), (1.0 - v if flip else v)
    sc *= 2.0
    return (cx + sc * (x0 + u * e1x + v * e2x - cx), cy + sc * (y0 + u * e1y + v * e2y - cy),
            cz + sc * (z0 + u * e1z + v * e2z - cz))


@helper
def _eye_on_line(px, py, pz, qx, qy, qz, bx0, by0, bz0, bx1, by1, bz1, r):
    """The eye at fraction r (uniform in [0, 1)) of the part of the line from p through q,
    continued past q, that runs inside the box: (whether there is one, the eye)."""
    s0, s1 = _box_cut(px, py, pz, qx, qy, qz, bx0, by0, bz0, bx1, by1, bz1)
    uu = s0 + r * (s1 - s0)
    return s0 < s1, qx + uu * (qx - px), qy + uu * (qy - py), qz + uu * (qz - pz)


@helper
def _ray(ex, ey, ez, qx, qy, qz, eps):
    """The ray from eye e through window point q: (ok, the distance L from e to q, origin —
    q backed off by eps toward e —, unit direction); ok is False when e and q coincide."""
    dx, dy, dz = qx - ex, qy - ey, qz - ez
    L = np.sqrt(dx * dx + dy * dy + dz * dz)
    inv = 1.0 / L
    dx, dy, dz = dx * inv, dy * inv, dz * inv
    return L > 0.0, L, qx - eps * dx, qy - eps * dy, qz - eps * dz, dx, dy, dz


@helper
def _ray32(qx, qy, qz, dx, dy, dz, eps32):
    """The ray toward window point q along d = q - eye (float64 or float32), normalised in
    float32 (what Embree receives; eight lanes a vector): (origin — q backed off by eps —,
    the eye distance, the unit direction)."""
    dist = np.sqrt(np.float32(dx * dx + dy * dy + dz * dz))
    inv = np.float32(1.0) / dist
    fx, fy, fz = np.float32(dx) * inv, np.float32(dy) * inv, np.float32(dz) * inv
    return np.float32(qx) - eps32 * fx, np.float32(qy) - eps32 * fy, np.float32(qz) - eps32 * fz, dist, fx, fy, fz


# -- ray generators ------------------------------------------------------------------------------


#: floats per ray row of the generators' output: origin, eye distance, direction, a flag
ROW = 8


@jit
def random_window_rays(seed, first, n, size, box_min, box_size, W, wi, eps, tol, R):
    """Rays ``first .. first+n-1`` of a batch of ``size`` rays from uniform eyes in the box
    through uniform points of window ``wi`` (a batch can be built and cast in pieces: ray i
    is the same whichever piece it is built in).

    A full batch (size = 64 x STRATA²) is stratified: 4 x 4 x 4 cells of the box times
    STRATA x STRATA cells of the window, one sample per pair, and built a window row at a
    time: the STRATA rays of row r under box cell c share one eye, jittered in the cell, and
    one draw of the row's strip height and column phase, so the row's window points are
    spaced a cell apart along a random line of its strip. Each ray's eye and window point
    are uniform in their cells as with independent draws; the rays of a row are coherent
    (Embree and the hit counters run faster on them), and the row's loop has no draw and
    runs vectorised in float32, eight lanes a vector — a third of the cost of two draws
    and float64 arithmetic per ray. Row k (= i // STRATA) takes draws 2k+1 (three 21-bit
    uniforms: the eye, steps of 5e-7 of a box cell) and 2k+2 (two 32-bit: the strip height
    and the phase). A smaller batch is plain uniform: ray i takes draws 2i+1 and 2i+2 for
    its own eye and window point.

    Fills ``R`` (float32, flat, ROW floats a ray: rows of a C-contiguous (n, ROW) array)
    with each ray's origin (0-2: the window point backed off by eps toward the eye), the
    distance L from the eye to the window point (3: the eye is origin + (eps - L) ·
    direction), its unit direction (4-6) and 1 (7). Embree reads the origin and direction
    rows as views (a 32-byte row costs it no more than a packed one), and rows of a power
    of two let LLVM store whole vectors; the indices are unsigned so that numba adds no
    negative-index wraparound, which would keep LLVM from vectorising. Rays from an eye on
    or behind the window's plane (flag 0 while building; a full batch's row as a whole)
    are then compacted away, the others kept in order; returns the count kept.
    """
    g = STRATA
    s0 = np.uint64(seed)
    ox, oy, oz = W[wi, 0], W[wi, 1], W[wi, 2]
    ux, uy, uz = W[wi, 3], W[wi, 4], W[wi, 5]
    vx, vy, vz = W[wi, 6], W[wi, 7], W[wi, 8]
    nx, ny, nz = W[wi, 9], W[wi, 10], W[wi, 11]
    bx, by, bz = box_min[0], box_min[1], box_min[2]
    u8 = np.uint64(ROW)
    eps32 = np.float32(eps)
    bad = 0
    if size == 64 * g * g:
        sx, sy, sz = 0.25 * box_size[0], 0.25 * box_size[1], 0.25 * box_size[2]
        fw = 1.0 / g
        fw32 = np.float32(fw)
        ux32, uy32, uz32 = np.float32(ux), np.float32(uy), np.float32(uz)
        i = first
        stop = first + n
        while i < stop:  # a row (or the part of one in this piece) at a time
            k = np.uint64(2) * np.uint64(i // g)
            cell = i >> 12
            row = (i // g) & (g - 1)
            a0, a1, a2 = _thirds(_mix(s0 + (k + np.uint64(1)) * GOLDEN))
            h, ph = _halves(_mix(s0 + (k + np.uint64(2)) * GOLDEN))
            ex = bx + ((cell & 3) + a0) * sx
            ey = by + (((cell >> 2) & 3) + a1) * sy
            ez = bz + (((cell >> 4) & 3) + a2) * sz
            t = (row + h) * fw
            # the row is kept or dropped as a whole: whether its eye lies on the room side of
            # the window's plane (every window point is as far from it along n)
            keep = (ex - ox) * nx + (ey - oy) * ny + (ez - oz) * nz > tol
            flag = np.float32(1.0) if keep else np.float32(0.0)
            # the row in float32 (what Embree receives), eight lanes a vector: window points
            # within a float32 rounding of the float64 ones
            px, py, pz = np.float32(ox + t * vx), np.float32(oy + t * vy), np.float32(oz + t * vz)
            ex32, ey32, ez32, ph32 = np.float32(ex), np.float32(ey), np.float32(ez), np.float32(ph)
            c0 = i & (g - 1)
            c1 = min(g, c0 + stop - i)
            base = i - first - c0  # the row's column 0 in this piece's rows
            for col in range(c0, c1):
                s = (np.float32(col) + ph32) * fw32
                qx, qy, qz = px + s * ux32, py + s * uy32, pz + s * uz32
                dx, dy, dz = qx - ex32, qy - ey32, qz - ez32
                o0, o1, o2, dist, fx, fy, fz = _ray32(qx, qy, qz, dx, dy, dz, eps32)
                r = u8 * np.uint64(base + col)
                R[r], R[r + np.uint64(1)], R[r + np.uint64(2)], R[r + np.uint64(3)] = o0, o1, o2, dist
                R[r + np.uint64(4)], R[r + np.uint64(5)], R[r + np.uint64(6)] = fx, fy, fz
                R[r + np.uint64(7)] = flag
            bad += 0 if keep else c1 - c0
            i += c1 - c0
    else:
        sx, sy, sz = box_size[0], box_size[1], box_size[2]
        for j in range(n):
            k = np.uint64(2) * np.uint64(first + j)
            a0, a1, a2 = _thirds(_mix(s0 + (k + np.uint64(1)) * GOLDEN))
            a3, a4, _unused = _thirds(_mix(s0 + (k + np.uint64(2)) * GOLDEN))
            ex, ey, ez = bx + a0 * sx, by + a1 * sy, bz + a2 * sz
            qx = ox + a3 * ux + a4 * vx
            qy = oy + a3 * uy + a4 * vy
            qz = oz + a3 * uz + a4 * vz
            dx, dy, dz = qx - ex, qy - ey, qz - ez
            keep = dx * nx + dy * ny + dz * nz < -tol
            o0, o1, o2, dist, fx, fy, fz = _ray32(qx, qy, qz, dx, dy, dz, eps32)
            r = u8 * np.uint64(j)
            R[r], R[r + np.uint64(1)], R[r + np.uint64(2)], R[r + np.uint64(3)] = o0, o1, o2, dist
            R[r + np.uint64(4)], R[r + np.uint64(5)], R[r + np.uint64(6)] = fx, fy, fz
            R[r + np.uint64(7)] = 1.0 if keep else 0.0
            bad += not keep
    return n if bad == 0 else _compact(R, 0, n)  # the usual case: every ray kept


@jit
def pixel_rays(W, wi, width, height, stride, start, count, eye, eps, R):
    """Rays from ``eye`` through pixels ``start .. start+count-1`` of window ``wi``'s grid of
    every ``stride``-th pixel centre (row-major, row 0 at the top, the same float64
    arithmetic as :meth:`meshprep.core.room.Window.pixel_centers`), origins backed off by eps.
    Fills ``R`` as :func:`random_window_rays` does (origin 0-2, direction 4-6; 3 and 7 are
    0), a pixel row at a time: the inner loop has no division and runs vectorised."""
    ncols = (width + stride - 1) // stride
    ex, ey, ez = eye[0], eye[1], eye[2]
    wox, woy, woz = W[wi, 0], W[wi, 1], W[wi, 2]
    wux, wuy, wuz = W[wi, 3], W[wi, 4], W[wi, 5]
    wvx, wvy, wvz = W[wi, 6], W[wi, 7], W[wi, 8]
    u8 = np.uint64(ROW)
    row = start // ncols
    c0 = start - row * ncols
    j = 0
    while j < count:
        t = 1.0 - (row * stride + 0.5) / height
        c1 = min(ncols, c0 + count - j)
        base = j - c0  # ray index of column 0 of this row
        for col in range(c0, c1):
            s = (col * stride + 0.5) / width
            qx = wox + s * wux + t * wvx
            qy = woy + s * wuy + t * wvy
            qz = woz + s * wuz + t * wvz
            dx, dy, dz = qx - ex, qy - ey, qz - ez
            inv = 1.0 / np.sqrt(dx * dx + dy * dy + dz * dz)
            dx, dy, dz = dx * inv, dy * inv, dz * inv
            r = u8 * np.uint64(base + col)
            R[r] = qx - eps * dx
            R[r + np.uint64(1)] = qy - eps * dy
            R[r + np.uint64(2)] = qz - eps * dz
            R[r + np.uint64(3)] = 0.0
            R[r + np.uint64(4)] = dx
            R[r + np.uint64(5)] = dy
            R[r + np.uint64(6)] = dz
            R[r + np.uint64(7)] = 0.0
        j += c1 - c0
        c0 = 0
        row += 1


@jit
def _compact(R, m, n):
    """Keep the rows m .. m+n-1 of ``R`` whose flag (7) is set, in order, from row m on;
    returns the row count after them (the usual case, all kept, moves none)."""
    u8 = np.uint64(ROW)
    m0 = m
    for j in range(n):
        r = u8 * (np.uint64(m0) + np.uint64(j))
        if R[r + np.uint64(7)] != 0.0:
            w = u8 * np.uint64(m)
            if w != r:
                for c in range(ROW):
                    R[w + np.uint64(c)] = R[r + np.uint64(c)]
            m += 1
    return m


@jit
def _fixed_eye_rays(A, n, W, eps, S, R, m):
    """Rays for the attempts 0 .. n-1 of ``A`` (rows 0-2 an eye, 3-5 a target point p):
    the ray from the eye through the first window the segment eye→p crosses from the room
    side, or none. Written as rows from row m of ``R`` (up to 7 rows past the last are
    overwritten); returns the row count after them. ``S`` is scratch (8, n + 8). The loops
    run a window at a time over every attempt, without a branch: LLVM vectorises them."""
    u8 = np.uint64(ROW)
    for j in range(n):
        S[3, j] = 2.0  # the crossing's fraction of eye→p so far (2: none)
    for w in range(W.shape[0]):
        wox, woy, woz = W[w, 0], W[w, 1], W[w, 2]
        wux, wuy, wuz = W[w, 3], W[w, 4], W[w, 5]
        wvx, wvy, wvz = W[w, 6], W[w, 7], W[w, 8]
        nx, ny, nz = W[w, 9], W[w, 10], W[w, 11]
        iu, iv = W[w, 12], W[w, 13]
        for j in range(n):
            ex, ey, ez = A[0, j], A[1, j], A[2, j]
            dx, dy, dz = A[3, j] - ex, A[4, j] - ey, A[5, j] - ez
            denom = dx * nx + dy * ny + dz * nz
            num = (wox - ex) * nx + (woy - ey) * ny + (woz - ez) * nz
            sw = num / denom
            hx, hy, hz = ex + sw * dx, ey + sw * dy, ez + sw * dz
            a = ((hx - wox) * wux + (hy - woy) * wuy + (hz - woz) * wuz) * iu
            b = ((hx - wox) * wvx + (hy - woy) * wvy + (hz - woz) * wvz) * iv
            hit = ((denom < 0.0) & (num < 0.0) & (sw > 0.0) & (sw <= 1.0) & (sw < S[3, j])
                   & (a >= 0.0) & (a <= 1.0) & (b >= 0.0) & (b <= 1.0))
            S[0, j] = hx if hit else S[0, j]
            S[1, j] = hy if hit else S[1, j]
            S[2, j] = hz if hit else S[2, j]
            S[3, j] = sw if hit else S[3, j]
    for j in range((n + 7) & ~7):
        ok, L, ox_, oy_, oz_, dx, dy, dz = _ray(A[0, j], A[1, j], A[2, j], S[0, j], S[1, j], S[2, j], eps)
        w = u8 * (np.uint64(m) + np.uint64(j))
        R[w], R[w + np.uint64(1)], R[w + np.uint64(2)] = ox_, oy_, oz_
        R[w + np.uint64(3)] = L
        R[w + np.uint64(4)], R[w + np.uint64(5)], R[w + np.uint64(6)] = dx, dy, dz
        R[w + np.uint64(7)] = 1.0 if (ok and S[3, j] <= 1.0) else 0.0
    return _compact(R, m, n)


@jit
def _random_eye_rays(B, K, n, W, box_min, box_size, eps, S, R, m):
    """Rays for the attempts 0 .. n-1 of ``B`` (rows 0-2 a target point p, ``K`` its draw
    key): a uniform point q of a window that p lies beyond (chosen uniformly among those),
    then an eye uniform on the line from p through q where it runs inside the box — every
    such ray passes a window; none where p lies beyond no window or the line misses the
    box. Written as :func:`_fixed_eye_rays` writes its rays; a window at a time over every
    attempt, vectorised."""
    u8 = np.uint64(ROW)
    bx0, by0, bz0 = box_min[0], box_min[1], box_min[2]
    bx1, by1, bz1 = bx0 + box_size[0], by0 + box_size[1], bz0 + box_size[2]
    nw = W.shape[0]
    for j in range(n):
        S[3, j] = 0.0  # windows p lies beyond ((w - p)·n is the same for every point w of a window)
    for w in range(nw):
        wox, woy, woz, nx, ny, nz = W[w, 0], W[w, 1], W[w, 2], W[w, 9], W[w, 10], W[w, 11]
        for j in range(n):
            S[3, j] += 1.0 if (wox - B[0, j]) * nx + (woy - B[1, j]) * ny + (woz - B[2, j]) * nz > 0.0 else 0.0
    for j in range(n):
        r0, sa, sb = _thirds(_mix(K[j] + GOLDEN))
        S[4, j] = min(np.floor(r0 * S[3, j]), S[3, j] - 1.0)  # the pick-th of them
        S[5, j] = 0.0
        S[6, j], S[7, j] = sa, sb
    for w in range(nw):
        wox, woy, woz, nx, ny, nz = W[w, 0], W[w, 1], W[w, 2], W[w, 9], W[w, 10], W[w, 11]
        wux, wuy, wuz, wvx, wvy, wvz = W[w, 3], W[w, 4], W[w, 5], W[w, 6], W[w, 7], W[w, 8]
        for j in range(n):
            out = (wox - B[0, j]) * nx + (woy - B[1, j]) * ny + (woz - B[2, j]) * nz > 0.0
            pick = out & (S[5, j] == S[4, j])
            S[0, j] = wox + S[6, j] * wux + S[7, j] * wvx if pick else S[0, j]
            S[1, j] = woy + S[6, j] * wuy + S[7, j] * wvy if pick else S[1, j]
            S[2, j] = woz + S[6, j] * wuz + S[7, j] * wvz if pick else S[2, j]
            S[5, j] += 1.0 if out else 0.0
    for j in range((n + 7) & ~7):
        px, py, pz = B[0, j], B[1, j], B[2, j]
        qx, qy, qz = S[0, j], S[1, j], S[2, j]
        inside, ex, ey, ez = _eye_on_line(px, py, pz, qx, qy, qz, bx0, by0, bz0, bx1, by1, bz1,
                                          _unit(_mix(K[j] + np.uint64(2) * GOLDEN)))
        ok, L, ox_, oy_, oz_, dx, dy, dz = _ray(ex, ey, ez, qx, qy, qz, eps)
        w = u8 * (np.uint64(m) + np.uint64(j))
        R[w], R[w + np.uint64(1)], R[w + np.uint64(2)] = ox_, oy_, oz_
        R[w + np.uint64(3)] = L
        R[w + np.uint64(4)], R[w + np.uint64(5)], R[w + np.uint64(6)] = dx, dy, dz
        R[w + np.uint64(7)] = 1.0 if (ok and S[3, j] > 0.0 and inside) else 0.0
    return _compact(R, m, n)


@jit
def adaptive_rays(seed, faces, V, F, eye_f, neighbours, normals, visible, box_min, box_size, corners, W,
                  abs_rays, abs_finder, edge_points, edge_random_eyes, eps, R):
    """Rays around each face in ``faces`` (see ``VisibilitySampler.adaptive_phase``).

    Per face, ``abs_rays`` target points: random points of the face enlarged up to twofold
    about its centroid, the first ``abs_finder`` seen from the eye that found it, the rest
    from random eyes. Past each silhouette-candidate edge (a boundary, a neighbour not found
    yet, or a neighbour that turns its back on a box corner that sees this face's front),
    ``edge_points`` points just outside it, each seen from the finder's eye, the 8 box
    corners and ``edge_random_eyes`` random eyes.

    A random eye for target p: a uniform point w of a window that p lies beyond (chosen
    uniformly among those), then a uniform point of the line from p through w where it
    runs inside the box — every such ray passes a window. A fixed eye (the finder, a
    corner) gives the ray through the first window the segment eye→p crosses, or none.
    Fills ``R`` with rows as :func:`random_window_rays` does (origin just before the window
    point, eye distance, unit direction, 1); it must have room for ``rays_per_face x
    len(faces) + 8`` rows. Returns the count of rays. A face's random-eye neighbourhood
    rays are shared out in equal runs among the windows its centroid lies beyond (each ray
    keeps its window only if its own target point lies beyond it too), so nothing is drawn
    in vain; two runs at a time are computed without carried state straight into the next
    rows (LLVM vectorises the loop, the window picked per lane without a branch; up to 7
    rows past the runs are written and then overwritten) and then compacted in place. The
    finder's rays and the edge points' rays are first gathered as attempts (eye and target,
    or target and draw key) over several faces, then made into rays a window at a time over
    every attempt (:func:`_fixed_eye_rays`, :func:`_random_eye_rays`): vectorised, with no
    branch to mispredict on whether a segment crosses a window. Every draw is counter-based
    (a key per face and per edge from the kernel's stream, then counters), so no loop
    carries random state.
    """
    z = np.uint64(seed)
    nw = W.shape[0]
    bx0, by0, bz0 = box_min[0], box_min[1], box_min[2]
    bx1, by1, bz1 = bx0 + box_size[0], by0 + box_size[1], bz0 + box_size[2]
    u8 = np.uint64(ROW)
    wl = np.empty(nw, np.int64)  # the windows a face's centroid lies beyond
    n_finder = min(abs_finder, abs_rays)
    fixed_per_face = n_finder + 3 * edge_points * 9
    random_per_face = 3 * edge_points * edge_random_eyes
    # the attempts (eye and target, or target and draw key) gathered over faces, then made
    # into rays a few hundred at a time by the vectorised loops of _fixed_eye_rays and
    # _random_eye_rays
    cap = max(512, fixed_per_face, random_per_face)
    A = np.empty((6, cap + 8))
    B = np.empty((3, cap + 8))
    K = np.zeros(cap + 8, np.uint64)
    S = np.empty((8, cap + 8))
    na = nr_ = 0
    kf = np.uint64(0)
    m = 0
    n = faces.shape[0]
    for idx in range(n + 1):
        if idx == n or na + fixed_per_face > cap:
            m = _fixed_eye_rays(A, na, W, eps, S, R, m)
            na = 0
        if idx == n or nr_ + random_per_face > cap:
            m = _random_eye_rays(B, K, nr_, W, box_min, box_size, eps, S, R, m)
            nr_ = 0
        if idx == n:
            break
        f = faces[idx]
        a0, a1, a2 = F[f, 0], F[f, 1], F[f, 2]
        fx, fy, fz = np.float64(eye_f[f, 0]), np.float64(eye_f[f, 1]), np.float64(eye_f[f, 2])
        x0, y0, z0 = V[a0, 0], V[a0, 1], V[a0, 2]
        e1x, e1y, e1z = V[a1, 0] - x0, V[a1, 1] - y0, V[a1, 2] - z0
        e2x, e2y, e2z = V[a2, 0] - x0, V[a2, 1] - y0, V[a2, 2] - z0
        cx, cy, cz = x0 + (e1x + e2x) / 3.0, y0 + (e1y + e2y) / 3.0, z0 + (e1z + e2z) / 3.0
        nfx, nfy, nfz = normals[f, 0], normals[f, 1], normals[f, 2]
        if abs_rays > n_finder:
            # random-eye rays toward random points of the face enlarged up to twofold, through
            # random points of the windows the centroid lies beyond; ray r of the face draws at
            # counter 3r+1 .. 3r+3 after the face's key
            nb = 0
            for w in range(nw):
                if (W[w, 0] - cx) * W[w, 9] + (W[w, 1] - cy) * W[w, 10] + (W[w, 2] - cz) * W[w, 11] > 0.0:
                    wl[nb] = w
                    nb += 1
            if nb > 0:
                z, key = _draw(z)
                nr = abs_rays - n_finder
                # the rays shared out among those windows in equal runs, two runs at a time
                for gp in range(0, nb, 2):
                    ka, kb = wl[gp], wl[min(gp + 1, nb - 1)]
                    first = gp * nr // nb
                    split = (gp + 1) * nr // nb
                    cnt = min(gp + 2, nb) * nr // nb - first
                    aox, aoy, aoz, aux, auy, auz = W[ka, 0], W[ka, 1], W[ka, 2], W[ka, 3], W[ka, 4], W[ka, 5]
                    avx, avy, avz, anx, any_, anz = W[ka, 6], W[ka, 7], W[ka, 8], W[ka, 9], W[ka, 10], W[ka, 11]
                    box_, boy, boz, bux, buy, buz = W[kb, 0], W[kb, 1], W[kb, 2], W[kb, 3], W[kb, 4], W[kb, 5]
                    bvx, bvy, bvz, bnx, bny, bnz = W[kb, 6], W[kb, 7], W[kb, 8], W[kb, 9], W[kb, 10], W[kb, 11]
                    # no carried state: vectorised straight into rows m.., in whole vectors (the
                    # lanes past the runs are computed and overwritten: cheaper than a remainder)
                    for j in range((cnt + 7) & ~7):
                        r = first + j
                        b = r >= split  # the second window's run
                        wox, woy, woz = (box_ if b else aox), (boy if b else aoy), (boz if b else aoz)
                        k = key + np.uint64(3) * np.uint64(r) * GOLDEN
                        px, py, pz = _face_point(_mix(k + GOLDEN), cx, cy, cz, x0, y0, z0, e1x, e1y, e1z,
                                                 e2x, e2y, e2z)
                        _r0, sa, sb = _thirds(_mix(k + np.uint64(2) * GOLDEN))
                        qx = wox + sa * (bux if b else aux) + sb * (bvx if b else avx)
                        qy = woy + sa * (buy if b else auy) + sb * (bvy if b else avy)
                        qz = woz + sa * (buz if b else auz) + sb * (bvz if b else avz)
                        beyond = ((wox - px) * (bnx if b else anx) + (woy - py) * (bny if b else any_)
                                  + (woz - pz) * (bnz if b else anz)) > 0.0
                        inside, ex, ey, ez = _eye_on_line(px, py, pz, qx, qy, qz, bx0, by0, bz0, bx1, by1, bz1,
                                                          _unit(_mix(k + np.uint64(3) * GOLDEN)))
                        ok, L, ox_, oy_, oz_, dx, dy, dz = _ray(ex, ey, ez, qx, qy, qz, eps)
                        w = u8 * (np.uint64(m) + np.uint64(j))
                        R[w], R[w + np.uint64(1)], R[w + np.uint64(2)] = ox_, oy_, oz_
                        R[w + np.uint64(3)] = L
                        R[w + np.uint64(4)], R[w + np.uint64(5)], R[w + np.uint64(6)] = dx, dy, dz
                        R[w + np.uint64(7)] = 1.0 if (beyond and inside and ok) else 0.0
                    m = _compact(R, m, cnt)
        if n_finder > 0:
            z, kf = _draw(z)  # the key of the face's finder rays: ray j draws at counter j + 1
        for j in range(n_finder):  # the finder's rays toward random points of the enlarged face
            A[0, na], A[1, na], A[2, na] = fx, fy, fz
            A[3, na], A[4, na], A[5, na] = _face_point(_mix(kf + np.uint64(j + 1) * GOLDEN), cx, cy, cz,
                                                       x0, y0, z0, e1x, e1y, e1z, e2x, e2y, e2z)
            na += 1
        if edge_points == 0:
            continue
        for k in range(3):  # the face's silhouette-candidate edges
            ia, ib, io = F[f, k], F[f, (k + 1) % 3], F[f, (k + 2) % 3]
            g = neighbours[f, k]
            cand = g < 0
            if not cand:
                cand = not visible[g]
            if not cand:
                gx0, gy0, gz0 = V[F[g, 0], 0], V[F[g, 0], 1], V[F[g, 0], 2]
                for c in range(8):
                    sf = (corners[c, 0] - x0) * nfx + (corners[c, 1] - y0) * nfy + (corners[c, 2] - z0) * nfz
                    sg = ((corners[c, 0] - gx0) * normals[g, 0] + (corners[c, 1] - gy0) * normals[g, 1]
                          + (corners[c, 2] - gz0) * normals[g, 2])
                    if sf > 0.0 and sg <= 0.0:
                        cand = True
                        break
            if not cand:
                continue
            edx, edy, edz = V[ib, 0] - V[ia, 0], V[ib, 1] - V[ia, 1], V[ib, 2] - V[ia, 2]
            L_edge = np.sqrt(edx * edx + edy * edy + edz * edz)
            # outward in the face's plane: edge x normal, turned away from the opposite corner
            ox, oy, oz = edy * nfz - edz * nfy, edz * nfx - edx * nfz, edx * nfy - edy * nfx
            if ox * (V[io, 0] - V[ia, 0]) + oy * (V[io, 1] - V[ia, 1]) + oz * (V[io, 2] - V[ia, 2]) > 0.0:
                ox, oy, oz = -ox, -oy, -oz
            ol = np.sqrt(ox * ox + oy * oy + oz * oz)
            if not (ol > 0.0 and L_edge > 0.0):
                continue
            ox, oy, oz = ox / ol, oy / ol, oz / ol
            # the edge's key: point i draws at counter i + 1, the keys of its random eyes follow
            z, ke = _draw(z)
            for i in range(edge_points):
                t, r = _halves(_mix(ke + np.uint64(i + 1) * GOLDEN))
                delta = L_edge * np.exp(LN10 * (-3.0 + 2.5 * r))
                px = V[ia, 0] + t * edx + delta * ox
                py = V[ia, 1] + t * edy + delta * oy
                pz = V[ia, 2] + t * edz + delta * oz
                for c in range(9):  # seen from the finder's eye and the 8 box corners
                    if c == 0:
                        A[0, na], A[1, na], A[2, na] = fx, fy, fz
                    else:
                        A[0, na], A[1, na], A[2, na] = corners[c - 1, 0], corners[c - 1, 1], corners[c - 1, 2]
                    A[3, na], A[4, na], A[5, na] = px, py, pz
                    na += 1
                for e in range(edge_random_eyes):
                    B[0, nr_], B[1, nr_], B[2, nr_] = px, py, pz
                    K[nr_] = _mix(ke + np.uint64(edge_points + 1 + i * edge_random_eyes + e) * GOLDEN)
                    nr_ += 1
    return m


@helper
def _from_behind(c, dx, dy, dz, nx, ny, nz):
    """Whether a ray of direction d meets a face of facing class c and normal n from behind:
    class 0 (every box point sees its front) never, class 2 (none does) always, class 1 (its
    plane cuts the box) when d·n > 0."""
    return c == 2 or (c == 1 and dx * nx + dy * ny + dz * nz > 0.0)


@jit
def reduce_hits(prim, ray_ids, D, word, normals, n_model, known, new_face, new_ray, back_out):
    """Sort each ray's hit (rays from eyes in the box) into: a front hit on a model face,
    a hit from behind (listed in ``back_out``, to be sent on), or nothing.

    ``word`` is this thread's int32 per face: bits 0-1 the facing class
    (:func:`meshprep.cull.exact.facing_classes`), bit 2 "met by this thread", bits 3-31 the count
    of front hits — one read and one write per hit. The thread's first front hit on a face
    sets bit 2 and, when the face is not ``known``, lists it in (``new_face``,
    ``new_ray``): a face it has listed once is known once its batch is merged, and since a
    thread takes its batches in task order, the first batch in task order to hit a face
    still lists it (what the sampler's merge needs to stay deterministic). One sampling
    run per set of words. Returns (listed, back hits)."""
    k = 0
    nb_ = 0
    for i in range(prim.shape[0]):
        p = prim[i]
        if p < 0:
            continue
        q = np.uint64(p)  # unsigned indices: no negative-index wraparound code (11 % off the loop)
        v = word[q]
        c = v & 3
        # _from_behind, with the direction and normal read only where the class needs them
        if c != 0 and (c == 2 or D[i, 0] * normals[q, 0] + D[i, 1] * normals[q, 1] + D[i, 2] * normals[q, 2] > 0.0):
            back_out[np.uint64(nb_)] = i
            nb_ += 1
            continue
        if p >= n_model:
            continue
        if (v & 4) != 0:  # the usual case: a face this thread has met before
            word[q] = v + 8
        else:
            word[q] = v + 12
            if not known[q]:
                new_face[np.uint64(k)] = p
                new_ray[np.uint64(k)] = ray_ids[i]
                k += 1
    return k, nb_


@jit
def add_counts(word, total):
    """``total`` += the front-hit counts (bits 3-31) of a thread's words (:func:`reduce_hits`)."""
    for i in range(total.shape[0]):
        total[i] += word[i] >> 3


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
        step = t + EXACT * extent + ADVANCE * t
        O_out[j, 0], O_out[j, 1], O_out[j, 2] = ox + step * dx, oy + step * dy, oz + step * dz
        D_out[j, 0], D_out[j, 1], D_out[j, 2] = D[i, 0], D[i, 1], D[i, 2]


@jit
def view_counts(prim, D, facing, normals, n_model, masks, missing, back_out):
    """Validation: for each front hit on a model face, +1 covered and +1 ``missing[k]``
    for each mask k that removed the face; hits from behind are listed (by the face's
    facing class, or the sign of d·n where its plane cuts the box). Returns (covered, back)."""
    covered = 0
    nb_ = 0
    for i in range(prim.shape[0]):
        p = prim[i]
        if p < 0:
            continue
        if _from_behind(facing[p], D[i, 0], D[i, 1], D[i, 2], normals[p, 0], normals[p, 1], normals[p, 2]):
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
