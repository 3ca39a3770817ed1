import numpy as np
import pytest
from conftest import shared

from meshprep.formats.probes import (
    direction_to_equirect,
    equirect_directions,
    equirect_solid_angles,
    read_hdr,
    write_hdr,
)
from meshprep.infra.errors import InputError


def test_hdr_round_trip(tmp_path, rng):
    image = (rng.random((16, 32, 3)) * 10.0 ** rng.uniform(-3, 5, (16, 32, 1))).astype(np.float32)
    write_hdr(tmp_path / "a.hdr", image)
    back = read_hdr(tmp_path / "a.hdr")
    assert back.shape == image.shape
    # RGBE keeps ~8 bits of mantissa relative to the pixel's largest channel
    assert np.all(np.abs(back - image) <= image.max(axis=2, keepdims=True) / 128)


def test_corrupt_hdr_refused(tmp_path):
    (tmp_path / "x.hdr").write_bytes(b"not an image")
    with pytest.raises(InputError, match="not a Radiance HDR"):
        read_hdr(tmp_path / "x.hdr")
    good = shared("sky", "pisa.hdr").read_bytes()
    (tmp_path / "cut.hdr").write_bytes(good[: len(good) // 3])
    with pytest.raises(InputError, match="cut.hdr"):
        read_hdr(tmp_path / "cut.hdr")


def test_reads_real_probes():
    image = read_hdr(shared("sky", "rooitou_park_1k.hdr"))
    assert image.shape == (512, 1024, 3) and image.max() > 1e4  # unclipped sun


def test_equirect_solid_angles_cover_the_sphere():
    omega = equirect_solid_angles(64, 32)
    assert omega.sum() == pytest.approx(4 * np.pi, rel=1e-12)
    d = equirect_directions(64, 32)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1)
    # the centre column looks north, a quarter to the right looks east, row 0 is up
    assert d[16, 32, 1] > 0.99 or d[15, 31, 1] > 0.99
    assert d[16, 48, 0] > 0.99 or d[15, 47, 0] > 0.99
    assert d[0, 0, 2] > 0.99


def test_direction_to_equirect_inverts_pixel_centres():
    d = equirect_directions(64, 32)
    col, row = direction_to_equirect(d, 64, 32)
    assert np.allclose(row, np.arange(32)[:, None] * np.ones((1, 64)), atol=1e-9)
    assert np.allclose(col, np.ones((32, 1)) * np.arange(64)[None, :], atol=1e-9)
