"""Real, orthonormal spherical harmonics up to order 2 and projection of radiance on them.

Basis and constants as in Ramamoorthi & Hanrahan, "An Efficient Representation for
Irradiance Environment Maps", SIGGRAPH 2001, eq. 3, with (x, y, z) the unit direction;
coefficient order L00, L1-1, L10, L11, L2-2, L2-1, L20, L21, L22.
"""

import math

import numpy as np

# the paper's 0.282095, 0.488603, 1.092548, 0.315392, 0.546274, to full precision
C0 = 0.5 / math.sqrt(math.pi)
C1 = math.sqrt(3 / (4 * math.pi))
C2 = math.sqrt(15 / (4 * math.pi))
C20 = math.sqrt(5 / (16 * math.pi))
C22 = math.sqrt(15 / (16 * math.pi))
NAMES = ("L00", "L1-1", "L10", "L11", "L2-2", "L2-1", "L20", "L21", "L22")


def n_coefficients(order):
    """4 for order 1, 9 for order 2."""
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order!r}")
    return (order + 1) ** 2


def basis(directions, order=2):
    """(..., n_coef) float64: the real SH basis at unit ``directions`` (..., 3)."""
    d = np.asarray(directions, np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = [np.full_like(x, C0), C1 * y, C1 * z, C1 * x]
    if order >= 2:
        out += [C2 * x * y, C2 * y * z, C20 * (3 * z * z - 1), C2 * x * z, C22 * (x * x - y * y)]
    return np.stack(out[: n_coefficients(order)], axis=-1)


def project(radiance, directions, omega, order=2):
    """SH coefficients (n_coef, 3) of ``radiance`` (H, W, 3) sampled at ``directions``
    (H, W, 3) with pixel solid angles ``omega`` (H, W) [sr]: L_lm = sum L Y_lm d(omega)."""
    Y = basis(directions, order)  # (H, W, n_coef)
    w = np.asarray(omega, np.float64)[..., None] * np.asarray(radiance, np.float64)  # (H, W, 3)
    return np.einsum("hwk,hwc->kc", Y, w)


def evaluate(coefficients, directions):
    """Radiance (..., 3) reconstructed from ``coefficients`` (n_coef, 3) at ``directions``."""
    c = np.asarray(coefficients, np.float64)
    order = 1 if len(c) == 4 else 2
    return basis(directions, order) @ c


#: cosine-lobe convolution per band (Ramamoorthi & Hanrahan 2001, eq. 8): A0 = pi, A1 = 2 pi / 3, A2 = pi / 4
A_HAT = (math.pi, 2 * math.pi / 3, math.pi / 4)


def irradiance(coefficients, normals):
    """Irradiance (..., 3) on surfaces with unit ``normals`` (..., 3) from radiance SH
    ``coefficients`` (n_coef, 3): E(n) = sum_l A_l sum_m L_lm Y_lm(n)."""
    c = np.asarray(coefficients, np.float64)
    order = 1 if len(c) == 4 else 2
    bands = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2][: len(c)])
    weights = np.array(A_HAT)[bands]
    return basis(normals, order) @ (c * weights[:, None])


def rotate_z(coefficients, phi):
    """SH coefficients (n_coef, ...) of the environment turned by ``phi`` [rad] about +z
    (counter-clockwise seen from above: east towards north). Each pair of bands (l, ±m)
    turns by m·phi: L1-1, L11 as (y, x); L2-1, L21 as (yz, xz); L2-2, L22 as (2xy, x²-y²)
    by 2·phi."""
    c = np.array(coefficients, np.float64, copy=True)
    cos1, sin1, cos2, sin2 = math.cos(phi), math.sin(phi), math.cos(2 * phi), math.sin(2 * phi)
    pairs = [(3, 1, cos1, sin1)]  # (index of m > 0 "x-like", index of m < 0 "y-like", cos, sin)
    if len(c) >= 9:
        pairs += [(7, 5, cos1, sin1), (8, 4, cos2, sin2)]
    out = c.copy()
    for ix, iy, co, si in pairs:
        out[ix] = co * c[ix] - si * c[iy]
        out[iy] = si * c[ix] + co * c[iy]
    return out
