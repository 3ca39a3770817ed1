"""Every numerical tolerance of meshprep, in one place (after trimesh's ``tol``).

A tolerance that compares lengths is a share of a length the caller names — the scene's
extent, a triangle's size — so that a model behaves the same at 1/1000 and 1000 times its
size and at georeferenced coordinates (10^6 m). Change one here and every stage that
compares that kind of quantity follows; each constant says who reads it.
"""

#: exact cull passes: a face is behind a plane (back-facing from a box corner, outside a
#: shaft plane, its facing class) only when it is behind by more than this share of the
#: scene's extent; also the offset of a ray's origin past its eye or window point
EXACT = 1e-6

#: a point lies in a plane (an eye in a window's plane sees nothing through it; a box
#: corner on a shaft plane bounds nothing) within this share of the scene's extent
PLANE = 1e-9

#: a ray sent on through a back face restarts past the face's plane by EXACT of the extent
#: plus this share of the distance already travelled (float32 rounding grows with it)
ADVANCE = 1e-5

#: a triangle is degenerate when its area is at most (AREA x its mesh's extent)²; a
#: cross product is zero below AREA x the product of its factors' lengths
AREA = 1e-12

#: relative slack of a broad phase (k-d tree radii, bounding boxes), so that touching
#: candidates are not lost to rounding
BROAD_PHASE = 1e-9

#: barycentric and segment-parameter margin of the exact triangle-triangle test
TRIANGLE = 1e-9

#: coplanar triangles: every corner of one within this share of its size from the other's plane
COPLANAR = 1e-7

#: a window's u and v are perpendicular within this cosine; its area is positive when above
#: AREA_WINDOW x the longer side squared
PERPENDICULAR = 1e-6
AREA_WINDOW = 1e-9

#: shadow rays start this many float32 ulps (at the scene's half extent, Embree's precision
#: there) off the surface along the normal, and at least SHADOW_MIN_OFFSET [m]
SHADOW_ULPS = 64
SHADOW_MIN_OFFSET = 1e-3

#: SH transfer rays start this share of the scene's extent off the surface, and at least
#: TRANSFER_MIN_OFFSET [m]
TRANSFER_OFFSET = 1e-5
TRANSFER_MIN_OFFSET = 1e-4

#: the numpy reference caster ignores hits nearer than this [m] (self-hits at the origin)
REFERENCE_MIN_T = 1e-9


def shadow_offset(extent):
    """float [m]: the shadow rays' origin offset for a scene ``extent`` [m] across."""
    return max(SHADOW_MIN_OFFSET, SHADOW_ULPS * 2.0**-23 * 0.5 * float(extent))


def transfer_offset(extent):
    """float [m]: the transfer rays' origin offset for a scene ``extent`` [m] across."""
    return max(TRANSFER_MIN_OFFSET, TRANSFER_OFFSET * float(extent))
