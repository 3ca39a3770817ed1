"""The runtime's per-vertex shading (docs/design.md, "Shading equation"), evaluated on the CPU:
the reference the GLSL shader is tested against, and a fast path for headless use.

For one time position the per-step constants — which float word and which bit hold the
step's shadow bit, the sun's direction and irradiance, the sky's SH coefficients, the
exposure — are computed once (:func:`step_constants`), as the seed system passed them to
its vertex shader as constants; then every vertex costs one pass over its attributes:

    bit    = floor(word / 2**b) mod 2                    (exact in float32)
    E      = bit · E_sun · max(0, n·l) + Σ_i T_i · S_i
    colour = srgb( clamp(2**stops · ρ/π · E, 0, 1) )
"""

import os
from dataclasses import dataclass

import numba as nb
import numpy as np

from .shadows import BITS_PER_FLOAT

if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    # OpenMP, then numba's own work queue; TBB last (an old TBB only warns and is skipped)
    nb.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


@dataclass(frozen=True)
class StepConstants:
    """What the shader needs for one lapse entry (float32 where the shader sees it)."""

    index: int  # lapse entry
    step: int  # shadow step
    word: int  # float word holding the step's bit
    divisor: float  # 2**bit, exact in float32
    sun_direction: np.ndarray  # (3,) float32, unit, towards the sun (ENU)
    sun_rgb: np.ndarray  # (3,) float32, irradiance
    sky_sh: np.ndarray  # (k, 3) float32, k = 4 or 9
    stops: float  # exposure [stops]; the multiplier is 2**stops
    time_local: str = ""

    @property
    def exposure(self):
        return float(2.0 ** self.stops)


def step_constants(entry, stops=None, offset_stops=0.0, index=None):
    """:class:`StepConstants` for one lapse entry (a dict of lapse.json's ``entries``).

    ``stops`` fixes the exposure (manual); by default the entry's automatic exposure
    (``exposure_stops``) plus ``offset_stops``.
    """
    step = int(entry["shadow_step"])
    e = entry["exposure_stops"] + offset_stops if stops is None else float(stops)
    return StepConstants(
        index=int(entry.get("index", 0) if index is None else index), step=step,
        word=step // BITS_PER_FLOAT, divisor=float(2.0 ** (step % BITS_PER_FLOAT)),
        sun_direction=np.asarray(entry["sun_direction_enu"], np.float32),
        sun_rgb=np.asarray(entry["sun_irradiance_rgb"], np.float32),
        sky_sh=np.asarray(entry["sky_sh_rgb"], np.float32), stops=float(e),
        time_local=entry.get("time_local", ""))


def srgb(x):
    """sRGB encoding of linear values in [0, 1] (the shader's last step)."""
    x = np.asarray(x)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)


def radiance(albedo, normals, bit, transfer, sun_direction, sun_rgb, sky_sh):
    """Linear radiance (n_verts, 3), float64: albedo/π · (bit · E_sun · max(0, n·l) + Σ T_i S_i)
    — the shading equation before exposure and display encoding."""
    sky_sh = np.asarray(sky_sh, np.float64)
    lambert = np.clip(np.asarray(normals, np.float64) @ np.asarray(sun_direction, np.float64), 0, None)
    E = (np.asarray(bit, np.float64) * lambert)[:, None] * np.asarray(sun_rgb, np.float64)[None] \
        + np.asarray(transfer, np.float64)[:, :len(sky_sh)] @ sky_sh
    return np.asarray(albedo, np.float64) / np.pi * E


def display(linear, stops):
    """Display colour in [0, 1]: sRGB of the linear values × 2**stops, clamped."""
    return srgb(np.clip(np.asarray(linear, np.float64) * 2.0**stops, 0.0, 1.0))


def evaluate_reference(albedo, normals, words, transfer, c):
    """float64 numpy reference: (n_verts, 3) display colour in [0, 1] (sRGB-encoded)."""
    w = np.asarray(words, np.float32)[:, c.word]
    q = np.floor(w / np.float32(c.divisor))
    bit = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
    return display(radiance(albedo, normals, bit, transfer, c.sun_direction, c.sun_rgb, c.sky_sh), c.stops)


#: sRGB curve sampled at LUT_SIZE + 1 points over [0, 1], read with linear interpolation by
#: the compiled path (max error about 2e-5, far under 1/255; the shader uses pow)
LUT_SIZE = 4096
SRGB_LUT = srgb(np.linspace(0.0, 1.0, LUT_SIZE + 1)).astype(np.float32)


@nb.njit(parallel=True, fastmath=False, cache=True)
def _evaluate(albedo, normals, words, transfer, word, divisor, l, sun, sh, scale, lut, out):
    n = albedo.shape[0]
    k = sh.shape[0]
    for v in nb.prange(n):
        w = words[v, word]
        q = np.floor(w / divisor)
        bit = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
        nl = normals[v, 0] * l[0] + normals[v, 1] * l[1] + normals[v, 2] * l[2]
        if nl < 0:
            nl = np.float32(0.0)
        direct = bit * nl
        for ch in range(3):
            e = direct * sun[ch]
            for i in range(k):
                e += transfer[v, i] * sh[i, ch]
            x = scale * albedo[v, ch] * e
            if x < 0:
                x = np.float32(0.0)
            elif x > 1:
                x = np.float32(1.0)
            f = x * np.float32(LUT_SIZE)
            j = min(int(f), LUT_SIZE - 1)
            a = f - np.float32(j)
            out[v, ch] = lut[j] + a * (lut[j + 1] - lut[j])
    return out


def evaluate(albedo, normals, words, transfer, c, out=None):
    """Display colour (n_verts, 3) float32 in [0, 1] for every vertex at step constants
    ``c`` — compiled, both cores, float32 like the shader. Inputs float32, contiguous:
    albedo (n, 3) linear, normals (n, 3), words (n, n_words) float23 masks, transfer
    (n, >= k) SH transfer."""
    if out is None:
        out = np.empty((len(albedo), 3), np.float32)
    k = c.sky_sh.shape[0]
    if transfer.shape[1] < k:
        raise ValueError(f"transfer has {transfer.shape[1]} coefficients, the sky {k}")
    return _evaluate(albedo, normals, words, transfer, np.int64(c.word), np.float32(c.divisor), c.sun_direction,
                     c.sun_rgb, c.sky_sh, np.float32(c.exposure / np.pi), SRGB_LUT, out)
