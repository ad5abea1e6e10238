"""shbmm.data.images: image files read as linear grey levels."""

import numpy as np
import pytest

from shbmm._util.io import write_png
from shbmm.data.images import read_image
from shbmm.scene.render import apply_gamma


def test_read_image_undoes_the_cameras_gamma(tmp_path):
    linear = np.linspace(0, 255, 64 * 64).reshape(64, 64)
    path = write_png(tmp_path / "g.png", apply_gamma(linear, 2.2))
    back = read_image(path, gamma=2.2)
    # 8-bit quantisation of the gamma-encoded image: at most half a level there, which the
    # inverse stretches by at most gamma (the slope of x**gamma on [0, 1] scaled to 0-255)
    assert np.abs(back - linear).max() <= 0.5 * 2.2 + 1e-9
    plain = read_image(path)
    assert plain.dtype == np.float32 and np.abs(plain - apply_gamma(linear, 2.2)).max() <= 0.5


def test_read_image_names_a_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"nothere\.png: not a readable image file"):
        read_image(tmp_path / "nothere.png")


def test_gamma_is_undone_in_the_images_float_type(tmp_path):
    # float32 in, float32 out: the same values the CLI computed before the reading moved here
    path = write_png(tmp_path / "g.png", np.linspace(0, 255, 100).reshape(10, 10))
    img = read_image(path)
    out = read_image(path, gamma=2.2)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, 255.0 * (img / 255.0) ** 2.2)
