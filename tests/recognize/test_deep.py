"""The deep baseline: dlib's 5 points from iBUG 68 and from the alignment anchors, the ResNet
descriptor on synthetic renders, the preset and its provenance, and the error without dlib."""

import sys

import numpy as np
import pytest

from shbmm._util.validation import ConfigError
from shbmm.data.ibug import DLIB5_IN_IBUG68, IBUG68_CANONICAL
from shbmm.geometry.mesh import CANONICAL_LANDMARKS
from shbmm.recognize import (
    DEEP_KINDS,
    RECOGNIZERS,
    crop_provenance,
    deep_features,
    dlib_points,
    face_descriptors,
    five_from_ibug68,
    make_recognizer,
    recognizer_name,
)
from shbmm.recognize.deep import CANONICAL_ANCHORS, CANONICAL_FIVE, DESCRIPTOR_SIZE

#: dlib's own 5-point template (``get_face_chip_details``, dlib/image_transforms/interpolation.h):
#: x grows to the image's right, y down, in units of the unpadded chip.
DLIB_TEMPLATE = np.array(
    [
        [0.8595674595992, 0.2134981538014],
        [0.6460604764104, 0.2289674387677],
        [0.1205750620789, 0.2137274526848],
        [0.3340850613712, 0.2290642403242],
        [0.4901123135679, 0.6277975316475],
    ]
)


def test_the_five_points_are_the_eye_corners_and_the_nose_base_in_dlibs_order():
    names = [CANONICAL_LANDMARKS[n] for n in ("ex_l", "en_l", "ex_r", "en_r", "sn")]
    np.testing.assert_array_equal(IBUG68_CANONICAL[list(DLIB5_IN_IBUG68)], names)
    assert DLIB5_IN_IBUG68 == (45, 42, 36, 39, 33)  # iBUG 46, 43, 37, 40, 34 counted from 1
    five = five_from_ibug68(IBUG68_CANONICAL)
    np.testing.assert_array_equal(five, CANONICAL_FIVE)
    # the same left-to-right order as dlib's template (subject's left eye = image right)
    assert np.argsort(-five[:4, 0]).tolist() == np.argsort(-DLIB_TEMPLATE[:4, 0]).tolist()
    assert five[4, 1] < five[:4, 1].min()  # the nose base below the eyes (canonical y is up)
    stack = np.stack([IBUG68_CANONICAL, IBUG68_CANONICAL + 1])
    np.testing.assert_array_equal(five_from_ibug68(stack)[1], CANONICAL_FIVE + 1)
    with pytest.raises(ConfigError, match="68, 2"):
        five_from_ibug68(np.zeros((5, 2)))


def test_points_from_anchors_are_the_canonical_layout_under_the_anchors_similarity():
    # the canonical face at 0.58 px/mm, image y down, turned 10 degrees: exact similarity
    t = np.deg2rad(10)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])

    def place(p):
        return (0.58 * (p * [1, -1])) @ rot.T + [64, 60]

    anchors = np.stack([place(CANONICAL_ANCHORS), np.full((3, 2), np.nan)])
    pts = dlib_points(anchors)
    np.testing.assert_allclose(pts[0], place(CANONICAL_FIVE), atol=1e-9)
    assert np.isnan(pts[1]).all()
    # the anchors are the eye centres and inner-lip centre of the iBUG layout
    np.testing.assert_allclose(CANONICAL_ANCHORS[0], IBUG68_CANONICAL[36:42].mean(0))
    np.testing.assert_allclose(CANONICAL_ANCHORS[2], IBUG68_CANONICAL[60:68].mean(0))
    with pytest.raises(ConfigError, match="3, 2"):
        dlib_points(np.zeros((1, 5, 2)))


def test_the_preset_names_a_deep_kind_that_needs_no_fit():
    spec = RECOGNIZERS["dlib-resnet"]
    assert spec.features in DEEP_KINDS and spec.metric == "euclidean" and not spec.needs_fit
    assert recognizer_name("dlib-resnet") == "dlib-resnet/euclidean"
    assert make_recognizer("dlib-resnet/cosine").metric == "cosine"
    prov = crop_provenance(["dlib-resnet/euclidean", "lbph/chi2"])
    assert set(prov["kinds"]) == {"lbph", "dlib_resnet"}
    assert prov["kinds"]["dlib_resnet"]["padding"] == 0.25
    assert prov["kinds"]["dlib_resnet"]["jitters"] == 0
    assert crop_provenance(["dlib-resnet/euclidean"])["kinds"].keys() == {"dlib_resnet"}


def test_without_dlib_one_line_names_the_extra(monkeypatch):
    from shbmm.recognize import deep

    deep._descriptor.cache_clear()
    monkeypatch.setitem(sys.modules, "dlib", None)  # import dlib raises ImportError
    try:
        with pytest.raises(ConfigError, match=r"pip install 'shbmm\[detect\]'") as err:
            face_descriptors(np.zeros((1, 32, 32)), np.full((1, 5, 2), 10.0))
        assert "\n" not in str(err.value)
    finally:
        deep._descriptor.cache_clear()
    # rows without points need no dlib at all
    out = face_descriptors(np.zeros((1, 32, 32)), np.full((1, 5, 2), np.nan))
    assert out.shape == (1, DESCRIPTOR_SIZE) and np.isnan(out).all()


def test_the_inputs_are_checked():
    with pytest.raises(ConfigError, match="points"):
        face_descriptors(np.zeros((2, 32, 32)), np.zeros((1, 5, 2)))
    with pytest.raises(ConfigError, match="kind"):
        deep_features("vgg", np.zeros((1, 16)), np.zeros((1, 3, 2)))
    with pytest.raises(ConfigError, match="anchors"):
        deep_features("dlib_resnet", np.zeros((1, 16)), None)
    with pytest.raises(ConfigError, match="square"):
        deep_features("dlib_resnet", np.zeros((1, 15)), np.zeros((1, 3, 2)))


# --- the descriptor on synthetic renders (dlib needed) --------------------------------------

_RENDERS: dict = {}


def _faces():
    """Subjects 0 and 1, frontal, under flashes f08 and f09 (a small light change): images,
    truth anchors (pupils, stomion: the model's own set) and truth 5 points."""
    if not _RENDERS:
        from shbmm.data.synthetic import render_subject
        from shbmm.scene.rigs import get_rig

        row = {n: i for i, n in enumerate(CANONICAL_LANDMARKS)}
        out = []
        for seed in (0, 1):
            for r in render_subject(seed, get_rig("pie"), "frontal", ["f08", "f09"], resolution=60):
                lm = r.landmarks
                anchors = lm[[row["ps_r"], row["ps_l"], row["sto"]]]
                five = lm[[row[n] for n in ("ex_l", "en_l", "ex_r", "en_r", "sn")]]
                out.append((r.image, anchors, five))
        _RENDERS["x"] = [np.stack(a) for a in zip(*out, strict=True)]
    return _RENDERS["x"]


def test_anchor_points_land_near_the_true_eye_corners_and_nose():
    _, anchors, five = _faces()
    err = np.abs(dlib_points(anchors) - five)
    assert np.isfinite(err).all() and err.max() < 3.0  # pixels, on a 128 x 128 image


@pytest.mark.slow
def test_descriptors_separate_identities_more_than_a_small_light_change():
    pytest.importorskip("dlib")
    pytest.importorskip("face_recognition_models")
    images, anchors, _ = _faces()
    raw = images.reshape(len(images), -1)
    d = deep_features("dlib_resnet", raw, anchors)
    assert d.shape == (4, DESCRIPTOR_SIZE) and d.dtype == np.float32
    assert np.all((np.linalg.norm(d, axis=1) > 0.5) & (np.linalg.norm(d, axis=1) < 2.0))
    dist = np.linalg.norm(d[:, None] - d[None], axis=-1)
    assert np.all(dist[[0, 2], [1, 3]] < dist[[0, 0, 1, 1], [2, 3, 2, 3]].min())
    # the same image twice: distance 0 (no jitter, deterministic)
    again = deep_features("dlib_resnet", raw[:1], anchors[:1])
    np.testing.assert_array_equal(again[0], d[0])
    # a failed fit (no anchors) matches nothing
    miss = anchors[:2].copy()
    miss[1] = np.nan
    part = deep_features("dlib_resnet", raw[:2], miss)
    assert np.isnan(part[1]).all() and np.array_equal(part[0], d[0])


def test_one_descriptor_is_128_d_and_repeatable():
    pytest.importorskip("dlib")
    pytest.importorskip("face_recognition_models")
    images, _, five = _faces()
    a = face_descriptors(images[:1], five[:1])
    b = face_descriptors(images[:1], five[:1])
    assert a.shape == (1, DESCRIPTOR_SIZE) and np.isfinite(a).all()
    assert 0.5 < np.linalg.norm(a) < 2.0  # order one, though not normalised by dlib
    assert np.linalg.norm(a - b) == 0.0
