"""Similarity alignment of 2-D baselines' crops (shbmm.recognize.align)."""

from __future__ import annotations

import numpy as np
import pytest

from shbmm.recognize.align import CROP_ANCHORS, aligned_crops, crop_settings, similarity_transform


def test_similarity_transform_recovers_a_known_one_exactly():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 100, (5, 2))
    th, s, t = np.deg2rad(17.0), 0.6, np.array([3.0, -8.0])
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    m = similarity_transform(src, src @ (s * rot).T + t)
    np.testing.assert_allclose(m, np.hstack([s * rot, t[:, None]]), atol=1e-12)


def test_a_mirrored_point_set_gives_a_rotation_not_a_reflection():
    src = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 5.0]])
    m = similarity_transform(src, src * [-1, 1])
    assert np.linalg.det(m[:, :2]) > 0


def test_crops_put_the_anchors_where_crop_anchors_says():
    """Three bright dots at the anchors of a rotated, scaled face land on CROP_ANCHORS."""
    h = w = 128
    anchors = np.array([[40.0, 50.0], [80.0, 46.0], [62.0, 90.0]])
    yy, xx = np.mgrid[:h, :w]
    img = sum(np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 4.0) for u, v in anchors)
    crops = aligned_crops(img[None].astype(np.float32), anchors[None], size=64)
    assert crops.shape == (1, 64, 64) and crops.dtype == np.float32
    from scipy import ndimage

    lab, n = ndimage.label(crops[0] > 0.3)
    got = np.array(ndimage.center_of_mass(crops[0], lab, range(1, n + 1)))[:, ::-1]  # (u, v)
    want = CROP_ANCHORS * 64
    # the three anchors do not fit a similarity exactly: within a pixel of their targets
    for p in want:
        assert np.min(np.linalg.norm(got - p, axis=1)) < 1.5, (got, want)


def test_a_failed_fit_gives_a_nan_crop_and_settings_are_recorded():
    imgs = np.ones((2, 32, 32), np.float32)
    anch = np.array([[[8, 10], [24, 10], [16, 26]], [[np.nan] * 2] * 3], float)
    crops = aligned_crops(imgs, anch, size=16)
    assert np.isfinite(crops[0]).all() and np.isnan(crops[1]).all()
    assert crop_settings(16)["size"] == 16


@pytest.mark.parametrize(
    "args, message",
    [
        ((np.zeros((2, 8, 8)), np.zeros((3, 3, 2))), "expected (m, H, W) images and (m, 3, 2)"),
        ((np.zeros((1, 8, 8)), np.zeros((1, 3, 2))), "the points coincide"),
    ],
)
def test_bad_input_is_one_clear_error(args, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        aligned_crops(*args)
