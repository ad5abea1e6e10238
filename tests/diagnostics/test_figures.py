"""Figures of shbmm.diagnostics.figures: written, of the expected layout, and the shadow overlay
exact."""

import numpy as np
import pytest

from shbmm._util.io import read_png
from shbmm.diagnostics.figures import scene_figure, shadow_figure, shadow_overlay


@pytest.mark.slow
def test_scene_figure_is_written(tmp_path):
    p = scene_figure(tmp_path / "scene.png", subjects=(0,), yale_subjects=(1,))
    img = read_png(p)
    assert img.shape[0] > 100 and img.shape[1] > 1000 and np.ptp(img) > 100


def test_shadow_figure_is_written(tmp_path, default_model):
    p = shadow_figure(tmp_path / "shadows.png", default_model, cases=[("pie", 8, "frontal", "f04")])
    img = read_png(p)
    assert img.shape[1] > 800 and np.ptp(img) > 100


def test_shadow_overlay_paints_exactly_the_mask_red():
    img = np.arange(12.0).reshape(3, 4) * 20
    mask = np.zeros((3, 4), bool)
    mask[1, 2] = mask[0, 0] = True
    out = shadow_overlay(img, mask)
    assert out.shape == (3, 4, 3)
    np.testing.assert_array_equal(out[mask], [[40, 40, 255]] * 2)
    np.testing.assert_allclose(out[~mask], np.repeat(0.8 * img[~mask][:, None], 3, axis=1))


def test_shadow_overlay_refuses_a_mask_of_another_shape():
    with pytest.raises(ValueError, match=r"mask: expected shape \(3, 4\), got \(4, 3\)"):
        shadow_overlay(np.zeros((3, 4)), np.zeros((4, 3), bool))
