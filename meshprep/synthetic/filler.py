"""CAD filler: what modellers added where the scanner could not reach, with the defects
``meshprep split`` must repair: huge triangles, self-intersecting blocks, duplicated faces,
and parts lying on or buried inside the scanned surface."""

import numpy as np

from meshprep.core.mesh import Mesh
from meshprep.synthetic.temple import DIM

LABELS = ("hole_patch", "intersecting_block", "buried_block", "duplicate")

_BOX_FACES = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                       [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])


def _box(center, half, yaw_deg=0.0):
    """(8, 3) corners and (12, 3) outward faces of a box turned by ``yaw_deg`` about z."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    unit = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    return np.asarray(center) + (unit * np.asarray(half)) @ R.T, _BOX_FACES.copy()


def make_filler(holes):
    """The filler mesh and a label per face (index into :data:`LABELS`).

    Parameters
    ----------
    holes : list of dict — the scan's holes (``center``, ``normal``, ``radius_m``); each gets
        a square patch 3.2 radii wide in the hole's plane, so it covers the hole and also
        lies on the scanned surface around it.
    """
    V, F, label = [], [], []

    def add(verts, faces, kind):
        F.append(np.asarray(faces) + sum(len(v) for v in V))
        V.append(np.asarray(verts, float))
        label.append(np.full(len(faces), LABELS.index(kind), np.int8))

    for hole in holes:
        c, n = np.asarray(hole["center"]), np.asarray(hole["normal"])
        n = n / np.linalg.norm(n)
        axis = int(np.argmax(np.abs(n)))
        if abs(n[axis]) > np.cos(np.radians(3.0)):  # a modeller snaps a patch to the plane it covers
            n = np.eye(3)[axis] * np.sign(n[axis])
        t = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        t /= np.linalg.norm(t)
        w = np.cross(n, t)
        r = 1.6 * hole["radius_m"]
        quad = np.array([c - r * t - r * w, c + r * t - r * w, c + r * t + r * w, c - r * t + r * w])
        faces = np.array([[0, 1, 2], [0, 2, 3]])
        if np.cross(quad[1] - quad[0], quad[2] - quad[0]) @ n < 0:
            faces = faces[:, ::-1]
        add(quad, faces, "hole_patch")

    # two restoration blocks lying on the stylobate, crossing each other
    top = DIM.top
    a, fa = _box((DIM.half_x - 8.0, 0.0, top + 0.7), (2.4, 0.6, 0.7), 0.0)
    b, fb = _box((DIM.half_x - 8.0, 0.4, top + 0.9), (2.0, 0.5, 0.9), 38.0)
    add(a, fa, "intersecting_block")
    add(b, fb, "intersecting_block")
    # a block modelled inside the steps (the krepidoma is solid): redundant
    c, fc = _box((-DIM.half_x + 6.0, 0.0, top * 0.5), (3.0, 1.5, 0.4), 0.0)
    add(c, fc, "buried_block")
    # faces modelled twice: the first patch and one face of block a
    dup_v = V[0][F[0][0]] if holes else a[fa[0]]
    add(dup_v, [[0, 1, 2]], "duplicate")
    add(a[fa[4]], [[0, 1, 2]], "duplicate")

    mesh = Mesh(np.concatenate(V), np.concatenate(F), None, "filler")
    return mesh, np.concatenate(label)
