"""The runtime's per-vertex shading (docs/design.md, "Shading equation"), evaluated on the CPU:
the reference the GLSL shader is tested against, and a fast path for headless use.

For one time position the per-step constants — which float word and which bit hold the
step's shadow bit, the sun's direction and irradiance, the sky's SH coefficients, the
exposure — are computed once (:func:`step_constants`), as the seed system passed them to
its vertex shader as constants; then every vertex costs one pass over its attributes:

    bit    = floor(word / 2**b) mod 2                    (exact in float32)
    E      = bit · E_sun · max(0, n·l) + Σ_i T_i · S_i
    colour = srgb( clamp(2**stops · ρ/π · E, 0, 1) )

Where the package has them, bake's lighting options change three things: a soft sun's
second bit-plane makes ``bit`` a visible share (:mod:`~meshprep.bake.softsun`), continuous
shadows give the state between two steps (:mod:`~meshprep.bake.shadowtimes`, with
:func:`constants_at` at a float entry position), and bounced sunlight adds ``(U · w) E_sun``
to E (:mod:`~meshprep.bake.sunbounce`).
"""

import dataclasses
import os
from dataclasses import dataclass

import numba as nb
import numpy as np

from meshprep.bake.shadows import BITS_PER_FLOAT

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
    # continuous shadows (:mod:`meshprep.bake.shadowtimes`): the position between ``step``
    # and the next step, that step's word and divisor, and the parts of a step; 0 parts:
    # the mask's bit alone, the seed's shadows
    fraction: float = 0.0
    word_next: int = 0
    divisor_next: float = 1.0
    subdivisions: int = 0
    # bounced sunlight (:mod:`meshprep.bake.sunbounce`): the entry's weights of the four
    # basis functions of the day; None: none
    bounce_weights: np.ndarray = None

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
        time_local=entry.get("time_local", ""),
        bounce_weights=(np.asarray(entry["sun_bounce_weights"], np.float32) if "sun_bounce_weights" in entry
                        else None))


def constants_at(lapse, position, stops=None, offset_stops=0.0, continuous=True):
    """:class:`StepConstants` at a continuous entry position ``position`` (a float in
    [0, entries - 1]): the sun's direction on the great circle between the two entries, its
    irradiance, the sky's SH and the automatic exposure blended linearly, and — where
    ``continuous`` — the shadow state between steps (a step position ``position /
    sky_per_step``). At a whole position the entry's own values, exactly."""
    from meshprep.bake.shadowtimes import slerp, subdivisions

    entries = lapse["entries"]
    p = min(max(float(position), 0.0), len(entries) - 1.0)
    k = min(int(np.floor(p)), len(entries) - 1)
    u = p - k
    c = step_constants(entries[k], stops=stops, offset_stops=offset_stops, index=k)
    if u > 0 and k + 1 < len(entries):
        a, b = entries[k], entries[k + 1]
        d = slerp(np.array([a["sun_direction_enu"]]), np.array([b["sun_direction_enu"]]), np.array([u]))[0]

        def blend(key):
            return (1 - u) * np.asarray(a[key], np.float64) + u * np.asarray(b[key], np.float64)

        e = blend("exposure_stops") + offset_stops if stops is None else float(stops)
        c = dataclasses.replace(c, sun_direction=d.astype(np.float32),
                                sun_rgb=blend("sun_irradiance_rgb").astype(np.float32),
                                sky_sh=blend("sky_sh_rgb").astype(np.float32), stops=float(e))
        if "sun_bounce_weights" in a and "sun_bounce_weights" in b:
            c = dataclasses.replace(c, bounce_weights=blend("sun_bounce_weights").astype(np.float32))
    if not continuous:
        return c
    n_steps = int(lapse["shadow_steps"])
    s = p / int(lapse["sky_per_step"])
    t = min(int(np.floor(s)), n_steps - 1)
    nxt = min(t + 1, n_steps - 1)
    return dataclasses.replace(c, step=t, word=t // BITS_PER_FLOAT, divisor=float(2.0 ** (t % BITS_PER_FLOAT)),
                               fraction=float(s - t) if nxt > t else 0.0, word_next=nxt // BITS_PER_FLOAT,
                               divisor_next=float(2.0 ** (nxt % BITS_PER_FLOAT)),
                               subdivisions=subdivisions(n_steps))


def _decode(words, word, divisor):
    q = np.floor(np.asarray(words, np.float32)[:, word] / np.float32(divisor))
    return q - np.float32(2.0) * np.floor(q / np.float32(2.0))


def step_state(words, soft, word, divisor):
    """(n,) float32: a step's shadow state — the mask's bit, or with a soft sun's second
    bit-plane (``soft``, :mod:`meshprep.bake.softsun`) the visible share 0, 1/3, 2/3, 1."""
    h = _decode(words, word, divisor)
    if soft is None:
        return h
    e = _decode(soft, word, divisor)
    third = np.float32(1.0) / np.float32(3.0)
    return np.where(h > 0, np.float32(1.0) - e * third, e * third).astype(np.float32)


def shadow_state(words, times, c, soft=None):
    """(n,) float32: every vertex's shadow state at constants ``c``, decoded as the shaders
    decode it — the mask's bit (a soft sun's share where ``soft`` is given), or with
    continuous shadows the state between two steps."""
    b0 = step_state(words, soft, c.word, c.divisor)
    if not c.subdivisions:
        return b0
    from meshprep.bake.shadowtimes import continuous_state

    return continuous_state(b0, step_state(words, soft, c.word_next, c.divisor_next), times, c.step, c.fraction,
                            c.subdivisions)


def srgb(x):
    """sRGB encoding of linear values in [0, 1] (the shader's last step)."""
    x = np.asarray(x)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)


def radiance(albedo, normals, bit, transfer, sun_direction, sun_rgb, sky_sh, bounce=None):
    """Linear radiance (n_verts, 3), float64: albedo/π · (bit · E_sun · max(0, n·l) + Σ T_i S_i
    [+ g · E_sun]) — the shading equation before exposure and display encoding; ``bounce``
    (n_verts,) the bounced sunlight g per unit sun irradiance, where there is one."""
    sky_sh = np.asarray(sky_sh, np.float64)
    lambert = np.clip(np.asarray(normals, np.float64) @ np.asarray(sun_direction, np.float64), 0, None)
    direct = np.asarray(bit, np.float64) * lambert
    if bounce is not None:
        direct = direct + np.asarray(bounce, np.float64)
    E = direct[:, None] * np.asarray(sun_rgb, np.float64)[None] \
        + np.asarray(transfer, np.float64)[:, :len(sky_sh)] @ sky_sh
    return np.asarray(albedo, np.float64) / np.pi * E


def display(linear, stops):
    """Display colour in [0, 1]: sRGB of the linear values × 2**stops, clamped."""
    return srgb(np.clip(np.asarray(linear, np.float64) * 2.0**stops, 0.0, 1.0))


def bounce_light(bounce, c):
    """(n,) float32: the bounced sunlight per unit sun irradiance at constants ``c`` from the
    ``_SUNBOUNCE`` basis (n, 4) — U · w in float32, as the shaders compute it; None where
    there is none."""
    if bounce is None or c.bounce_weights is None:
        return None
    U = np.asarray(bounce, np.float32)
    w = np.asarray(c.bounce_weights, np.float32)
    return ((U[:, 0] * w[0] + U[:, 1] * w[1]) + U[:, 2] * w[2]) + U[:, 3] * w[3]


def evaluate_reference(albedo, normals, words, transfer, c, times=None, soft=None, bounce=None):
    """float64 numpy reference: (n_verts, 3) display colour in [0, 1] (sRGB-encoded);
    ``times`` the ``_SHADOWTIME`` words where ``c`` has continuous shadows, ``soft`` the
    ``_SHADOWSOFT`` words of a soft sun, ``bounce`` the ``_SUNBOUNCE`` basis."""
    bit = shadow_state(words, times, c, soft)
    return display(radiance(albedo, normals, bit, transfer, c.sun_direction, c.sun_rgb, c.sky_sh,
                            bounce_light(bounce, c)), c.stops)


#: sRGB curve sampled at LUT_SIZE + 1 points over [0, 1], read with linear interpolation by
#: the compiled path (max error about 2e-5, far under 1/255; the shader uses pow)
LUT_SIZE = 4096
SRGB_LUT = srgb(np.linspace(0.0, 1.0, LUT_SIZE + 1)).astype(np.float32)


@nb.njit(parallel=True, fastmath=False, cache=True)
def _evaluate(albedo, normals, words, soft, has_soft, times, bounce, bw, has_bounce, transfer, word, divisor,
              word_next, divisor_next, step, fraction, parts, l, sun, sh, scale, lut, out):
    n = albedo.shape[0]
    k = sh.shape[0]
    third = np.float32(1.0) / np.float32(3.0)
    for v in nb.prange(n):
        q = np.floor(words[v, word] / divisor)
        bit = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
        if has_soft:  # a soft sun: the visible share from the second bit-plane
            q = np.floor(soft[v, word] / divisor)
            e = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
            bit = np.float32(1.0) - e * third if bit > 0 else e * third
        if parts > 0:  # continuous shadows: the state between two steps
            q = np.floor(words[v, word_next] / divisor_next)
            b1 = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
            if has_soft:
                q = np.floor(soft[v, word_next] / divisor_next)
                e = q - np.float32(2.0) * np.floor(q / np.float32(2.0))
                b1 = np.float32(1.0) - e * third if b1 > 0 else e * third
            if b1 != bit:
                change = np.float32(0.5)
                for i in range(4):
                    hi = np.floor(times[v, i] / np.float32(4096.0))
                    for code in (hi, times[v, i] - hi * np.float32(4096.0)):
                        if np.floor(code / parts) == step:
                            change = (code - step * parts + np.float32(0.5)) / parts
                if fraction >= change:
                    bit = b1
        nl = normals[v, 0] * l[0] + normals[v, 1] * l[1] + normals[v, 2] * l[2]
        if nl < 0:
            nl = np.float32(0.0)
        direct = bit * nl
        if has_bounce:
            direct += ((bounce[v, 0] * bw[0] + bounce[v, 1] * bw[1]) + bounce[v, 2] * bw[2]) + bounce[v, 3] * bw[3]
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


def evaluate(albedo, normals, words, transfer, c, out=None, times=None, soft=None, bounce=None):
    """Display colour (n_verts, 3) float32 in [0, 1] for every vertex at step constants
    ``c`` — compiled, both cores, float32 like the shader. Inputs float32, contiguous:
    albedo (n, 3) linear, normals (n, 3), words (n, n_words) float23 masks, transfer
    (n, >= k) SH transfer; ``times`` (n, 4) the ``_SHADOWTIME`` words where ``c`` has
    continuous shadows; ``soft`` (n, n_words) a soft sun's ``_SHADOWSOFT`` words; ``bounce``
    (n, 4) the ``_SUNBOUNCE`` basis of the bounced sunlight."""
    if out is None:
        out = np.empty((len(albedo), 3), np.float32)
    k = c.sky_sh.shape[0]
    if transfer.shape[1] < k:
        raise ValueError(f"transfer has {transfer.shape[1]} coefficients, the sky {k}")
    if c.subdivisions and times is None:
        raise ValueError("continuous shadow constants need the _SHADOWTIME words (times=)")
    times = np.zeros((1, 4), np.float32) if times is None else np.ascontiguousarray(times, np.float32)
    has_soft = soft is not None
    soft = np.ascontiguousarray(soft, np.float32) if has_soft else words
    has_bounce = bounce is not None and c.bounce_weights is not None
    bounce = np.ascontiguousarray(bounce, np.float32) if has_bounce else np.zeros((1, 4), np.float32)
    bw = np.asarray(c.bounce_weights if has_bounce else np.zeros(4), np.float32)
    return _evaluate(albedo, normals, words, soft, has_soft, times, bounce, bw, has_bounce, transfer,
                     np.int64(c.word), np.float32(c.divisor), np.int64(c.word_next), np.float32(c.divisor_next),
                     np.float32(c.step), np.float32(c.fraction), np.float32(c.subdivisions), c.sun_direction,
                     c.sun_rgb, c.sky_sh, np.float32(c.exposure / np.pi), SRGB_LUT, out)
