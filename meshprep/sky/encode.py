"""The sky's SH encoding per probe, with the sun masked out so it is not counted twice
(the sun is a separate, shadowed term of the shading equation)."""

import math

import numpy as np

from meshprep.formats.probes import probe_geometry
from meshprep.sky import sh
from meshprep.sky.sun import find_sun


def mask_sun(image, directions, omega, sun, grow_deg=None):
    """Copy of ``image`` with the sun's pixels (and a margin) replaced by the median of a ring
    around them. Returns (image, mask (H, W) bool)."""
    H, W = image.shape[:2]
    d = directions.reshape(-1, 3)
    om = np.asarray(omega).reshape(-1)
    pix = sun["pixels"]
    centre = sun["direction"]
    radius = float(np.degrees(np.arccos(np.clip((d[pix] @ centre).min(), -1, 1)))) if len(pix) else 0.0
    pitch = math.degrees(math.sqrt(float(om[pix].max()))) if len(pix) else 0.0
    grow = (1.5 * pitch + 0.5) if grow_deg is None else grow_deg
    r_mask = radius + grow
    cos_c = d @ centre
    mask = (cos_c > math.cos(math.radians(r_mask))) & (om > 0)
    ring = (cos_c <= math.cos(math.radians(r_mask))) & (cos_c > math.cos(math.radians(2 * r_mask + pitch))) & (om > 0)
    out = np.array(image, np.float64, copy=True).reshape(-1, 3)
    if ring.any():
        out[mask] = np.median(out[ring], axis=0)
    return out.reshape(H, W, 3), mask.reshape(H, W)


def encode_probe(image, mapping="equirect", order=1, keep_sun=False, above_horizon=None):
    """Sun and sky SH of one probe.

    Returns dict: ``sh`` (n_coef, 3) float64, ``sun`` (find_sun's dict), ``masked_sr``.
    """
    directions, omega = probe_geometry(image, mapping)
    if above_horizon is None:
        above_horizon = mapping == "equirect"
    sun = find_sun(image, directions, omega, above_horizon=above_horizon)
    radiance = image
    masked = 0.0
    if sun["found"] and not keep_sun:
        radiance, mask = mask_sun(image, directions, omega, sun)
        masked = float(np.asarray(omega)[mask].sum())
    return {"sh": sh.project(radiance, directions, omega, order), "sun": sun, "masked_sr": masked}
