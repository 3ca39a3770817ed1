"""The viewing region: an axis-aligned room box and the windows (display walls) in it.

Geometry every later stage needs: points inside the box, points on a window, the off-axis
("generalised perspective") projection for an eye and a window, and the shaft from the box
through a window that bounds everything the room can see through it.
"""

from dataclasses import dataclass

import numpy as np

from meshprep.core import tolerance


@dataclass(frozen=True)
class RoomBox:
    """Axis-aligned box of eye positions.

    Attributes
    ----------
    min, max : (3,) float64 [m, ENU] — opposite corners, ``min < max`` on every axis
    """

    min: np.ndarray
    max: np.ndarray

    @property
    def center(self):
        return (np.asarray(self.min) + np.asarray(self.max)) / 2

    @property
    def size(self):
        return np.asarray(self.max) - np.asarray(self.min)

    def corners(self):
        """(8, 3) float64 [m]: the box corners, bit i of the row index picks max on axis i."""
        idx = np.arange(8)
        bits = np.stack([(idx >> axis) & 1 for axis in range(3)], axis=1).astype(bool)
        return np.where(bits, np.asarray(self.max), np.asarray(self.min)).astype(np.float64)

    def sample(self, n, rng=None, method="random"):
        """Points uniformly distributed inside the box.

        Parameters
        ----------
        n : int — number of points
        rng : numpy Generator or int seed
        method : "random" (independent uniform) or "sobol" (scrambled Sobol', low discrepancy)

        Returns
        -------
        (n, 3) float64 [m]
        """
        rng = np.random.default_rng(rng)
        if method == "sobol":
            from scipy.stats import qmc

            unit = qmc.Sobol(d=3, scramble=True, seed=rng).random(n)
        elif method == "random":
            unit = rng.random((n, 3))
        else:
            raise ValueError(f"method must be 'random' or 'sobol', got {method!r}")
        return np.asarray(self.min) + unit * self.size

    def contains(self, points, tol=0.0):
        """(n,) bool: which of ``points`` (n, 3) lie inside the box (within ``tol`` [m])."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.all((p >= np.asarray(self.min) - tol) & (p <= np.asarray(self.max) + tol), axis=1)


@dataclass(frozen=True)
class Window:
    """A rectangular display wall.

    Attributes
    ----------
    origin : (3,) float64 [m] — the lower-left corner as seen from inside the room
    u : (3,) float64 [m] — width vector, pointing right as seen from inside
    v : (3,) float64 [m] — height vector, pointing up; ``u × v`` points back into the room
    pixels : (int, int) — resolution (width, height)
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    pixels: tuple = (1024, 768)
    name: str = "window"

    @property
    def normal(self):
        """(3,) float64: unit normal pointing back into the room (``u × v`` normalised)."""
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)

    @property
    def center(self):
        return np.asarray(self.origin) + 0.5 * (np.asarray(self.u) + np.asarray(self.v))

    @property
    def width(self):
        return float(np.linalg.norm(self.u))

    @property
    def height(self):
        return float(np.linalg.norm(self.v))

    @property
    def area(self):
        return float(np.linalg.norm(np.cross(self.u, self.v)))

    def corners(self):
        """(4, 3) float64 [m]: lower-left, lower-right, upper-right, upper-left (seen from inside)."""
        o, u, v = np.asarray(self.origin), np.asarray(self.u), np.asarray(self.v)
        return np.array([o, o + u, o + u + v, o + v], dtype=np.float64)

    def points(self, n, rng=None):
        """(n, 3) float64 [m]: points uniformly distributed on the window rectangle."""
        rng = np.random.default_rng(rng)
        st = rng.random((n, 2))
        return np.asarray(self.origin) + st[:, :1] * np.asarray(self.u) + st[:, 1:] * np.asarray(self.v)

    def pixel_centers(self, stride=1):
        """(n_rows, n_cols, 3) float64 [m]: centres of the window's pixels, row 0 at the top."""
        w, h = self.pixels
        s = (np.arange(0, w, stride) + 0.5) / w
        t = 1.0 - (np.arange(0, h, stride) + 0.5) / h
        return (np.asarray(self.origin)[None, None]
                + s[None, :, None] * np.asarray(self.u)[None, None]
                + t[:, None, None] * np.asarray(self.v)[None, None])

    def off_axis_projection(self, eye, near=0.1, far=10000.0):
        """Generalised perspective projection for an eye looking through this window.

        Kooima, "Generalized Perspective Projection" (2008): the frustum's apex is the eye
        and its near-plane rectangle is the window, scaled to the near distance. Eye
        positions on the room side only.

        Parameters
        ----------
        eye : (3,) float64 [m]
        near, far : float [m] — clip distances measured along the window normal

        Returns
        -------
        projection, view : (4, 4) float64 — OpenGL conventions (column vectors, NDC in
        [-1, 1]^3); ``projection @ view @ [p, 1]`` maps the window's corners to the NDC
        corners (±1, ±1).
        """
        eye = np.asarray(eye, dtype=np.float64)
        pa, pb, _, pc = self.corners()[[0, 1, 2, 3]]
        vr = np.asarray(self.u) / self.width
        vu = np.asarray(self.v) / self.height
        vn = self.normal  # towards the eye
        va, vb, vc = pa - eye, pb - eye, pc - eye
        d = -float(va @ vn)
        if d <= 0:
            raise ValueError(f"eye {eye.tolist()} is not on the room side of {self.name}")
        l = float(vr @ va) * near / d
        r = float(vr @ vb) * near / d
        b = float(vu @ va) * near / d
        t = float(vu @ vc) * near / d
        P = np.array([
            [2 * near / (r - l), 0, (r + l) / (r - l), 0],
            [0, 2 * near / (t - b), (t + b) / (t - b), 0],
            [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0, 0, -1, 0],
        ])
        M = np.eye(4)
        M[0, :3], M[1, :3], M[2, :3] = vr, vu, vn
        T = np.eye(4)
        T[:3, 3] = -eye
        return P, M @ T


@dataclass(frozen=True)
class Shaft:
    """Convex region beyond a window that holds every point visible from the box through it.

    ``planes`` (n_planes, 4) float64: rows (a, b, c, d); a point p is inside when
    a·x + b·y + c·z + d >= 0 for every row. Conservative: a point seen from some box point
    through the window is always inside (shaft culling, Haines & Wallace 1994).
    """

    planes: np.ndarray

    def contains(self, points, tol=0.0):
        """(n,) bool for ``points`` (n, 3) [m]; ``tol`` [m] widens the shaft."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.all(p @ self.planes[:, :3].T + self.planes[:, 3] >= -tol, axis=1)


def shaft(box, window):
    """The :class:`Shaft` from ``box`` through ``window``.

    For each window edge, of the planes through the edge and a box corner, the one with
    every box corner on its far side bounds the shaft (it is the most permissive); the
    window's own plane closes it on the room side.
    """
    corners = box.corners()  # (8, 3)
    w = window.corners()  # (4, 3)
    c = window.center
    scale = float(np.linalg.norm(box.size) + window.width + window.height)
    planes = []
    for k in range(4):
        a, b = w[k], w[(k + 1) % 4]
        normals = np.cross(b - a, corners - a)  # (8, 3): plane through edge and each corner
        lengths = np.linalg.norm(normals, axis=1)
        usable = lengths > tolerance.AREA * scale * scale
        normals = normals[usable] / lengths[usable, None]
        # planes through the window's own plane (a box corner in it) bound nothing
        toward = normals @ (c - a)
        keep = np.abs(toward) > tolerance.PLANE * scale
        normals = normals[keep] * np.sign(toward[keep])[:, None]  # window centre on + side
        side = (corners - a) @ normals.T  # (8, n_candidates)
        ok = np.all(side <= tolerance.PLANE * scale, axis=0)
        if not ok.any():  # the box straddles the edge's line: nothing to bound here
            continue
        # a supporting plane through the edge; ties are the same plane
        n = normals[np.flatnonzero(ok)[0]]
        planes.append(np.append(n, -n @ a))
    outward = -window.normal
    planes.append(np.append(outward, -outward @ c))
    return Shaft(np.array(planes))
