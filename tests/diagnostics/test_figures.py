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


# ---------------------------------------------------------------- the fit overview's face window

FRAME = (1080, 1920)  # a photograph's frame; the faces below are 30-60 px in it


def _corner_landmarks(rng, at=(40.0, 30.0), size=(30.0, 45.0), n=20):
    """``n`` landmarks (u, v) of a face whose landmark box is ``size`` at ``at``, two of them
    missing (NaN)."""
    pts = np.asarray(at) + rng.random((n, 2)) * np.asarray(size)
    pts[[0, -1]] = [at, np.add(at, size)]  # the box's corners exactly
    pts[[3, 7]] = np.nan
    return pts


@pytest.mark.parametrize("corner", ["top left", "bottom right", "middle"])
def test_face_box_holds_the_landmarks_with_the_margin_and_little_else(corner):
    from shbmm.diagnostics.figures import FACE_MARGIN, face_box

    h, w = FRAME
    at = {"top left": (4.0, 6.0), "bottom right": (w - 33.0, h - 47.0), "middle": (900.0, 500.0)}
    pts = _corner_landmarks(np.random.default_rng(0), at=at[corner])
    top, bottom, left, right = face_box(pts, FRAME)
    assert 0 <= top < bottom <= h and 0 <= left < right <= w
    ok = np.isfinite(pts).all(axis=1)
    (u0, v0), (u1, v1) = pts[ok].min(0), pts[ok].max(0)
    pad = FACE_MARGIN * max(u1 - u0, v1 - v0)  # 25 % of the larger side, each side
    assert left <= max(u0 - pad, 0) and right >= min(u1 + pad, w - 1) + 1
    assert top <= max(v0 - pad, 0) and bottom >= min(v1 + pad, h - 1) + 1
    assert right - left <= (u1 - u0) + 2 * pad + 3 and bottom - top <= (v1 - v0) + 2 * pad + 3
    assert (bottom - top) * (right - left) < 0.002 * h * w  # the face, not the frame


def test_face_box_falls_back_to_the_frame():
    from shbmm.diagnostics.figures import face_box

    assert face_box(np.full((5, 2), np.nan), FRAME) == (0, 1080, 0, 1920)
    assert face_box([[-500.0, -500.0], [-400.0, -450.0]], FRAME) == (0, 1080, 0, 1920)
    assert face_box([[10.0, 20.0]], (100, 100), margin=0) == (20, 21, 10, 11)  # one pixel


def test_fit_overview_panels_are_the_face_window_at_any_frame_size(small_model, tmp_path):
    """Issue 27: a face in a corner of a 1920 x 1080 frame was ~12 px in the overview. Every
    image panel now holds the face's window (its array is the window's), and the figure is
    as large in inches as for a cropped image."""
    from shbmm.data.synthetic import render_subject
    from shbmm.diagnostics.figures import face_box, fit_overview, overview_figure
    from shbmm.fitting.fit import fit_image
    from shbmm.fitting.lighting import frame_of_fit
    from shbmm.scene.rigs import get_rig

    r = render_subject(0, get_rig("pie"), "frontal", ["f08"], resolution=41)[0]
    small, lm = np.asarray(r.image, float), np.asarray(r.landmarks, float)
    h, w = FRAME
    dv, du = h - small.shape[0] - 2, w - small.shape[1] - 3  # the bottom-right corner
    big = 60 + 40 * np.random.default_rng(1).random(FRAME)  # a room behind the face
    big[dv : dv + small.shape[0], du : du + small.shape[1]] = small
    lm_big = lm + np.array([du, dv])
    fit = fit_image(big, lm_big, small_model)
    assert fit.posed
    fig = overview_figure(big, lm_big, fit, small_model)
    panels = [ax.images[0].get_array().shape for ax in fig.axes if ax.images]
    proj = frame_of_fit(fit, small_model, FRAME).screen[small_model.mesh.landmark_vertices, :2]
    top, bottom, left, right = face_box(np.vstack([lm_big, proj]), FRAME)
    assert len(panels) == 3 + 9 and set(panels) == {(bottom - top, right - left)}
    assert bottom - top < h / 6 and right - left < w / 10  # the face, not the frame
    inches = fig.get_size_inches()
    ref = overview_figure(small, lm, fit_image(small, lm, small_model), small_model)
    np.testing.assert_allclose(inches, ref.get_size_inches())
    for ax in fig.axes:  # overlays drawn in frame pixels do not widen the window
        if ax.images:
            assert sorted(ax.get_xlim()) == [left - 0.5, right - 0.5]
            assert sorted(ax.get_ylim()) == [top - 0.5, bottom - 0.5]
    img = read_png(fit_overview(big, lm_big, fit, small_model, tmp_path / "o.png"))
    assert np.ptp(img) > 100
