"""HDR sky probes: Radiance .hdr files and the equirect mapping.

Equirect convention (meshprep's, and the synthetic skies'): the image's centre column
looks north (+Y) and east (+X) is a quarter of the width to the right of it; row 0 is the
zenith, the last row the nadir. Pixel (row i, column j) has its centre at compass azimuth
``(((j + 0.5) / W) - 0.5) * 360°`` and elevation ``(0.5 - (i + 0.5) / H) * 180°``.
"""

import contextlib
import math
import os
import sys
from pathlib import Path

import numpy as np

from meshprep.infra.atomic import write_bytes
from meshprep.infra.errors import InputError


def read_probe(path):
    """(H, W, 3) float32 [linear radiance] from a Radiance ``.hdr``/``.pic`` or an OpenEXR ``.exr``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        return read_exr(path)
    if suffix in (".hdr", ".pic", ".rgbe"):
        return read_hdr(path)
    raise InputError(f"{path}: unknown probe format {suffix!r}; meshprep reads Radiance .hdr and OpenEXR .exr")


#: the most a compressed EXR can expand (zlib's limit is about 1032:1; a constant image in
#: ZIP blocks reaches that): a header claiming more pixels than this times its file is corrupt
EXR_MAX_RATIO = 4096


def read_exr(path):
    """(H, W, 3) float32 from an OpenEXR file's RGB(A) or R, G, B channels."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such EXR file")
    with _c_stderr() as said:  # libOpenEXR prints its own lines on a corrupt file: they join our one line
        return _read_exr(path, said)


def _read_exr(path, said):
    import OpenEXR

    def reason(exc):
        lines = [line.strip() for line in said().splitlines() if line.strip()]
        return (lines[0] if lines else str(exc)).replace(str(path) + ": ", "")

    try:
        with OpenEXR.File(str(path), header_only=True) as exr:
            (x0, y0), (x1, y1) = np.asarray(exr.header()["dataWindow"], np.int64).reshape(2, 2)
    except Exception as exc:
        raise InputError(f"{path}: cannot read as OpenEXR ({reason(exc)})") from None
    from meshprep.infra.claims import check_pixels

    width, height = int(x1 - x0 + 1), int(y1 - y0 + 1)
    check_pixels(path, width, height, "EXR image")  # before the pixels are allocated
    size = path.stat().st_size
    if width * height * 12 > EXR_MAX_RATIO * size + (1 << 20):
        raise InputError(f"{path}: the EXR header claims {width} x {height} pixels, more than its {size:,} bytes can "
                         f"hold at any compression (at most {EXR_MAX_RATIO}:1); the file is truncated or corrupt")
    try:
        with OpenEXR.File(str(path)) as exr:
            channels = exr.channels()
            if "RGB" in channels or "RGBA" in channels:
                pixels = np.asarray(channels["RGB" if "RGB" in channels else "RGBA"].pixels)[..., :3]
            elif all(c in channels for c in "RGB"):
                pixels = np.stack([np.asarray(channels[c].pixels) for c in "RGB"], axis=-1)
            else:
                raise InputError(f"{path}: EXR has no R, G, B channels (has {', '.join(channels)})")
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read as OpenEXR ({reason(exc)})") from None
    image = np.ascontiguousarray(pixels, dtype=np.float32)
    if image.ndim != 3 or not np.isfinite(image).all():
        raise InputError(f"{path}: EXR image holds NaN or infinite values, or is not a 2D RGB image")
    return np.clip(image, 0, None)


@contextlib.contextmanager
def _c_stderr():
    """Capture what C libraries write to file descriptor 2 while the block runs; yields a
    function that returns it so far."""
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lambda: (os.lseek(tmp.fileno(), 0, os.SEEK_SET), os.read(tmp.fileno(), 4096))[1].decode(
                "utf-8", "replace")
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def read_hdr(path):
    """(H, W, 3) float32 [linear radiance] from a Radiance RGBE file.

    Decodes flat, old-style and new-style run-length scanlines; values are
    ``(m + 0.5) * 2**(e - 136)`` as in Radiance's ``colr_color``. Only the standard
    orientation ``-Y H +X W`` is read.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such HDR file")
    data = path.read_bytes()
    if not data.startswith(b"#?"):
        raise InputError(f"{path}: not a Radiance HDR file (no '#?' signature)")
    try:
        image = _decode_rgbe(data, path)
    except InputError:
        raise
    except (ValueError, IndexError) as exc:
        raise InputError(f"{path}: corrupt HDR image ({exc})") from None
    if not np.isfinite(image).all():
        raise InputError(f"{path}: HDR image holds NaN or infinite values")
    return image


def _decode_rgbe(data, path=""):
    end = data.find(b"\n\n")
    if end < 0:
        raise ValueError("header has no end (blank line)")
    header = data[:end].decode("latin-1").splitlines()
    fmt = [line for line in header if line.startswith("FORMAT=")]
    if fmt and fmt[0].strip() != "FORMAT=32-bit_rle_rgbe":
        raise ValueError(f"unsupported {fmt[0].strip()}")
    line_end = data.find(b"\n", end + 2)
    if line_end < 0:
        raise ValueError("no resolution line")
    res = data[end + 2:line_end].decode("latin-1").split()
    if len(res) != 4 or res[0] != "-Y" or res[2] != "+X":
        raise ValueError(f"unsupported resolution line {' '.join(res)!r} (expected '-Y H +X W')")
    H, W = int(res[1]), int(res[3])
    if not (0 < H <= 65536 and 0 < W <= 65536):
        raise ValueError(f"bad size {W}x{H}")
    held = len(data) - line_end - 1
    if held < 4 * H:  # every scanline takes 4 bytes at least
        raise ValueError(f"claims {H} scanlines but holds {held} bytes of pixels")
    # the fewest bytes the claimed pixels take: run-length scanlines (8 <= W < 32768) hold each
    # channel in runs of at most 127 bytes, 2 bytes a run, after a 4-byte scanline header; other
    # widths are flat, 4 bytes a pixel. A file claiming more pixels than that (old-style runs, which
    # multiply without bound, or a crafted header) is refused before the image is allocated
    least = H * (4 + 8 * math.ceil(W / 127)) if 8 <= W < 32768 else 4 * W * H
    if held < least:
        raise ValueError(f"claims {W} x {H} pixels, more than run-length encoding packs into its {held:,} bytes "
                         f"of pixels (at least {least:,})")
    from meshprep.infra.claims import check_pixels

    check_pixels(path, W, H, "HDR image")
    buf = np.frombuffer(data, np.uint8)
    pos = line_end + 1
    out = np.empty((H, W, 4), np.uint8)
    for y in range(H):
        if pos + 4 > len(buf):
            raise ValueError(f"truncated at scanline {y} of {H}")
        b0, b1, b2, b3 = buf[pos:pos + 4]
        if b0 == 2 and b1 == 2 and (int(b2) << 8 | int(b3)) == W and 8 <= W < 32768:
            pos += 4
            for c in range(4):
                x = 0
                row = out[y, :, c]
                for _ in range(W + 1):
                    if x >= W:
                        break
                    count = int(buf[pos])
                    pos += 1
                    if count > 128:
                        count -= 128
                        if x + count > W:
                            raise ValueError(f"bad run in scanline {y}")
                        row[x:x + count] = buf[pos]
                        pos += 1
                    else:
                        if count == 0 or x + count > W:
                            raise ValueError(f"bad literal in scanline {y}")
                        row[x:x + count] = buf[pos:pos + count]
                        pos += count
                    x += count
        else:  # flat or old-style run-length pixels
            x, shift = 0, 0
            for _ in range(4 * W + 1):
                if x >= W:
                    break
                px = buf[pos:pos + 4]
                if len(px) < 4:
                    raise ValueError(f"truncated at scanline {y} of {H}")
                pos += 4
                if px[0] == 1 and px[1] == 1 and px[2] == 1:
                    count = int(px[3]) << shift
                    if x == 0 or x + count > W:
                        raise ValueError(f"bad old-style run in scanline {y}")
                    out[y, x:x + count] = out[y, x - 1]
                    x += count
                    shift += 8
                else:
                    out[y, x] = px
                    x += 1
                    shift = 0
    return from_rgbe(out)


def from_rgbe(texels):
    """(H, W, 3) float32 linear RGB from (H, W, 4) uint8 RGBE texels: ``(m + 0.5) * 2**(e -
    136)`` as in Radiance's ``colr_color``, black where ``e`` is 0. Exact: every such value is
    a float32."""
    e = texels[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    return ((texels[..., :3].astype(np.float64) + 0.5) * scale[..., None]).astype(np.float32)


def to_rgbe(image):
    """(H, W, 4) uint8: Radiance's shared-exponent encoding of linear RGB (H, W, 3) — the
    mantissas of value / 2**(e - 128) in 1/256 steps, and e; black where the brightest
    channel is below 1e-32. :func:`from_rgbe` of it gives back an image read from a Radiance
    file exactly."""
    img = np.maximum(np.asarray(image, np.float64), 0.0)
    top = img.max(axis=2)
    m, e = np.frexp(top)  # top = m * 2**e, m in [0.5, 1)
    scale = np.where(top > 1e-32, m * 256.0 / np.maximum(top, 1e-300), 0.0)
    out = np.zeros(img.shape[:2] + (4,), np.uint8)
    out[..., :3] = np.clip(np.floor(img * scale[..., None]), 0, 255)
    out[..., 3] = np.where(top > 1e-32, np.clip(e + 128, 0, 255), 0)
    return out


def write_hdr(path, image):
    """Write (H, W, 3) linear float radiance as Radiance RGBE (RLE), atomically."""
    import imagecodecs

    image = np.ascontiguousarray(image, dtype=np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (height, width, 3), got {image.shape}")
    write_bytes(path, imagecodecs.rgbe_encode(image))


def equirect_angles(width, height):
    """Pixel-centre (azimuth_rad (W,), elevation_rad (H,)) of an equirect image."""
    az = ((np.arange(width) + 0.5) / width - 0.5) * 2 * np.pi
    el = (0.5 - (np.arange(height) + 0.5) / height) * np.pi
    return az, el


def equirect_directions(width, height):
    """(H, W, 3) float64 [unit vector, ENU]: the direction of each pixel centre."""
    az, el = equirect_angles(width, height)
    A, E = np.meshgrid(az, el)
    return np.stack([np.sin(A) * np.cos(E), np.cos(A) * np.cos(E), np.sin(E)], axis=-1)


def equirect_solid_angles(width, height):
    """(H, W) float64 [sr]: solid angle of each pixel (exact for the pixel's band)."""
    edges = (0.5 - np.arange(height + 1) / height) * np.pi
    band = np.sin(edges[:-1]) - np.sin(edges[1:])  # (H,)
    return np.broadcast_to((2 * np.pi / width) * band[:, None], (height, width)).copy()


def direction_to_equirect(direction, width, height):
    """Continuous (column, row) pixel coordinates of unit ``direction`` (..., 3)."""
    d = np.asarray(direction, dtype=np.float64)
    az = np.arctan2(d[..., 0], d[..., 1])
    el = np.arcsin(np.clip(d[..., 2], -1, 1))
    col = (az / (2 * np.pi) + 0.5) * width - 0.5
    row = (0.5 - el / np.pi) * height - 0.5
    return col % width, row


def angular_directions(width):
    """Angular-map (light probe) pixel directions and solid angles, in the probe's frame.

    Ramamoorthi & Hanrahan's ``prefilter.c`` mapping: u = (j - W/2)/(W/2), v = (W/2 - i)/(W/2),
    r = sqrt(u² + v²) <= 1, theta = pi r, phi = atan2(v, u), direction (sin theta cos phi,
    sin theta sin phi, cos theta) — +z is the probe's view axis, -z straight behind it.
    Pixel solid angle (2 pi / W)² sin(theta) / theta (0 outside the disc).

    Returns (directions (W, W, 3) float64, omega (W, W) float64 [sr]).
    """
    c = (np.arange(width) + 0.5 - width / 2) / (width / 2)
    u = c[None, :].repeat(width, 0)
    v = -c[:, None].repeat(width, 1)
    r = np.hypot(u, v)
    theta = np.pi * r
    phi = np.arctan2(v, u)
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sinc = np.where(theta > 0, np.sin(theta) / theta, 1.0)
    omega = np.where(r <= 1.0, (2 * np.pi / width) ** 2 * sinc, 0.0)
    return d, omega


def probe_geometry(image, mapping):
    """(directions (H, W, 3), omega (H, W) [sr]) for an image in ``mapping``."""
    H, W = image.shape[:2]
    if mapping == "equirect":
        if W != 2 * H:
            raise InputError(f"an equirect probe is twice as wide as high; got {W}x{H}")
        return equirect_directions(W, H), equirect_solid_angles(W, H)
    if mapping == "angular":
        if W != H:
            raise InputError(f"an angular-map probe is square; got {W}x{H}")
        return angular_directions(W)
    raise InputError(f"unknown mapping {mapping!r}; use equirect or angular")
