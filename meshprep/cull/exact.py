"""cull's exact passes: tests that hold for every eye in the room box at once, so nothing
they remove can be seen (no sampling error).

- **back-facing**: a face whose plane has all 8 box corners behind it (by more than a
  scale-aware epsilon, :data:`meshprep.core.tolerance.EXACT` of the scene's extent) is
  back-facing from every eye in the box;
- **outside the shafts**: a face with all three corners behind one bounding plane of the
  shaft from the box through each window (:func:`meshprep.core.room.shaft`) cannot be reached
  by any segment from the box through a window;
- **facing classes**: which faces every box point sees from the front, from behind, or
  either (the sampler's and the validation's per-ray test needs only the last).
"""

import numpy as np

from meshprep.core import tolerance


def scale_epsilon(box, vertices):
    """Distance tolerance [m] for the exact tests: :data:`~meshprep.core.tolerance.EXACT` of the
    scene's extent (box and mesh)."""
    lo = np.minimum(np.min(vertices, axis=0), box.min)
    hi = np.maximum(np.max(vertices, axis=0), box.max)
    return tolerance.EXACT * float(np.max(hi - lo))


def face_planes(vertices, faces):
    """Unit normals (n_faces, 3) and first corners (n_faces, 3) of each face; degenerate
    faces get a zero normal (they are never removed by a plane test)."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    n[~ok] = 0.0
    return n, a


def backfacing(vertices, faces, box, eps, chunk=1 << 20):
    """(n_faces,) bool: faces whose plane has every corner of ``box`` behind it by more
    than ``eps`` [m]. Exact and conservative (a face seen edge-on from a corner is kept)."""
    corners = box.corners()
    out = np.zeros(len(faces), bool)
    for s in range(0, len(faces), chunk):
        n, a = face_planes(vertices, faces[s:s + chunk])
        # signed distance of every corner to every plane: (c - a)·n = c·n - a·n
        dist = n @ corners.T - np.einsum("ij,ij->i", n, a)[:, None]
        out[s:s + chunk] = np.all(dist < -eps, axis=1) & np.any(n != 0, axis=1)
    return out


def facing_classes(vertices, faces, box, eps, chunk=1 << 20):
    """(n_faces,) int8 per face: 0 when every point of ``box`` sees its front, 2 when none
    does, 1 when its plane cuts the box (within ``eps`` [m]) or it is degenerate. A ray
    from an eye in the box meets a class-0 face from the front and a class-2 face from
    behind, whatever its direction: only class 1 needs the per-ray test."""
    corners = box.corners()
    out = np.ones(len(faces), np.int8)
    for s in range(0, len(faces), chunk):
        n, a = face_planes(vertices, faces[s:s + chunk])
        dist = n @ corners.T - np.einsum("ij,ij->i", n, a)[:, None]
        ok = np.any(n != 0, axis=1)
        cls = out[s:s + chunk]
        cls[ok & np.all(dist > eps, axis=1)] = 0
        cls[ok & np.all(dist < -eps, axis=1)] = 2
    return out


def outside_shafts(vertices, faces, shafts, eps, chunk=1 << 20):
    """(n_faces,) bool: faces that lie entirely behind one bounding plane of every shaft
    (so that no segment from the box through any window reaches them)."""
    out = np.ones(len(faces), bool)
    for shaft in shafts:
        P = shaft.planes
        for s in range(0, len(faces), chunk):
            f = faces[s:s + chunk]
            behind = np.ones((len(f), len(P)), bool)
            for k in range(3):
                behind &= (vertices[f[:, k]] @ P[:, :3].T + P[:, 3]) < -eps
            out[s:s + chunk] &= behind.any(axis=1)
    return out


def room_inside_model(mesh, box, threads=None):
    """Whether the room box's centre lies inside the model: rays from it in 26 directions
    all meet a face, and nearly all (24 or more) from behind. A room inside a closed
    building or rock sees nothing through its windows: bad input, not a cull."""
    from meshprep.core.rays import EmbreeRays

    d = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                 np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = EmbreeRays([mesh], threads)
    try:
        hits = rays.first_hits(np.broadcast_to(np.asarray(box.center, np.float64), d.shape), d)
    finally:
        rays.close()
    if not hits["hit"].all():
        return False
    n, _ = face_planes(mesh.vertices, mesh.faces[hits["prim"]])
    return int((np.einsum("ij,ij->i", n, d) > 0).sum()) >= 24
