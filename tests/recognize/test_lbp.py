"""LBP codes against a brute-force definition, the uniform-pattern count, Ahonen histograms."""

import numpy as np
import pytest

from shbmm._util.validation import ConfigError
from shbmm.recognize import lbp_codes, lbp_histograms, uniform_labels


def _codes_by_hand(img, points, radius):
    """Ojala's definition pixel by pixel: bilinear neighbours, s(x) = [x >= 0]."""
    b = int(np.ceil(radius))
    h, w = img.shape
    out = np.zeros((h - 2 * b, w - 2 * b), int)
    for i in range(b, h - b):
        for j in range(b, w - b):
            code = 0
            for p in range(points):
                a = 2 * np.pi * p / points
                dy, dx = -radius * np.sin(a), radius * np.cos(a)  # offsets, then position:
                dy = round(dy) if abs(dy - round(dy)) < 1e-9 else dy  # the same rounding of
                dx = round(dx) if abs(dx - round(dx)) < 1e-9 else dx  # ties as the module's
                y0, x0 = i + int(np.floor(dy)), j + int(np.floor(dx))
                fy, fx = dy - np.floor(dy), dx - np.floor(dx)
                v = (1 - fy) * (1 - fx) * img[y0, x0]
                if fx:
                    v += (1 - fy) * fx * img[y0, x0 + 1]
                if fy:
                    v += fy * (1 - fx) * img[y0 + 1, x0]
                if fx and fy:
                    v += fy * fx * img[y0 + 1, x0 + 1]
                code += int(v >= img[i, j]) << p
            out[i - b, j - b] = code
    return out


@pytest.mark.parametrize(("points", "radius"), [(8, 1.0), (8, 2.0), (4, 1.5), (12, 2.5)])
def test_codes_are_the_brute_force_definition(points, radius):
    img = np.random.default_rng(points).integers(0, 6, (11, 10)).astype(float)  # many ties
    np.testing.assert_array_equal(
        lbp_codes(img, points=points, radius=radius), _codes_by_hand(img, points, radius)
    )


def test_uniform_patterns():
    lut, n = uniform_labels(8)
    assert n == 59 and lut.max() == 58 and (lut < 58).sum() == 58  # 58 uniform codes + 1 bin
    for p in (4, 6, 8, 10):
        assert uniform_labels(p)[1] == p * (p - 1) + 3
    # uniform: 0, 255 and runs of ones; non-uniform: 0b01010101, 0b00100100
    assert lut[0] != lut[255] and len({lut[0b00001111], lut[0b11110000], lut[0b00111000]}) == 3
    assert lut[0b01010101] == lut[0b00100100] == 58
    assert np.all(lut[np.sort(np.flatnonzero(lut < 58))] == np.arange(58))  # code order


def test_histograms_and_invariance_to_a_monotone_linear_map():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (3, 30, 30))
    h = lbp_histograms(img)
    assert h.shape == (3, 49 * 59)
    np.testing.assert_allclose(h.reshape(3, 49, 59).sum(-1), 1.0)
    np.testing.assert_allclose(lbp_histograms(2.5 * img + 7), h)  # gain and offset change nothing
    np.testing.assert_array_equal(lbp_histograms(img[1]), h[1])
    flat = lbp_histograms(np.full((20, 20), 9.0), grid=2)  # every code is 255 (all >= centre)
    lut, _ = uniform_labels(8)
    assert np.array_equal(np.flatnonzero(flat), lut[255] + 59 * np.arange(4))
    # the cells: a code image of 26 split in 7 parts by floor(i * 7 / 26)
    codes = lbp_codes(img[0])
    cell = lut[codes[: int(np.ceil(26 / 7)), : int(np.ceil(26 / 7))]]
    np.testing.assert_allclose(h[0, :59], np.bincount(cell.ravel(), minlength=59) / cell.size)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"image": np.ones((4, 4))}, "image: expected (H, W) or (m, H, W) larger than 4 pixels"),
        ({"points": 17}, "points:"),
        ({"radius": 0}, "radius:"),
        ({"grid": 40}, "grid:"),
    ],
)
def test_bad_input_is_one_line(kw, message):
    img = kw.pop("image", np.ones((12, 12)))
    with pytest.raises(ConfigError) as info:
        lbp_histograms(img, **kw)
    assert message in str(info.value)
