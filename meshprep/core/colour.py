"""Colour constants, in one place.

Albedo is linear RGB in [0, 1] inside meshprep; radiance is linear HDR until the display
step (exposure, clamp, sRGB) of :mod:`meshprep.runtime.evaluate`.
"""

import numpy as np

#: relative luminance of linear Rec. 709 / sRGB primaries (ITU-R BT.709-6, item 3.2):
#: Y = 0.2126 R + 0.7152 G + 0.0722 B
REC709_Y = np.array([0.2126, 0.7152, 0.0722])
REC709_Y.setflags(write=False)

#: albedo of a surface that carries none (mid grey, linear)
DEFAULT_ALBEDO = (0.5, 0.5, 0.5)

#: albedo given to the CAD filler, which carries none: the synthetic temple's plain marble
FILLER_ALBEDO = (0.62, 0.58, 0.52)


def srgb_to_linear(x):
    """Linear values in [0, 1] from sRGB-encoded ones in [0, 1] (IEC 61966-2-1's inverse
    transfer function: x / 12.92 up to 0.04045, ((x + 0.055) / 1.055)^2.4 above)."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
