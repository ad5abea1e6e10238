"""diagnostics.truth: the paper's 40 lightings of a subject and fit accuracy, against the truth
they are built from (few fits, small model)."""

import numpy as np
import pytest

from shbmm.diagnostics.truth import PAPER_DELIGHT, fit_accuracy, subject_lightings
from shbmm.scene.rigs import get_rig

RIG = get_rig("pie")
SINGLE = list(RIG.illuminations)  # 21 flashes and the ambient image
FLASHES = [n for n in SINGLE if RIG.illuminations[n].direction is not None]


@pytest.fixture(scope="module")
def lightings():
    return subject_lightings(2, n_multi=18, resolution=41)


def _parents(label: str) -> list[str]:
    name, _, used = label.partition("=")
    assert name.startswith("multi") and used, label
    return used.split("+")


def test_twenty_two_single_images_then_the_multi_light_sums(lightings):
    images, shadows, albedo, names, first = lightings
    assert len(SINGLE) == 22 and len(FLASHES) == 21 and RIG.ambient not in FLASHES
    assert images.shape == (40, 128, 128) and shadows.shape == images.shape
    assert shadows.dtype == bool and albedo.shape == (128, 128)
    assert names[:22] == SINGLE
    assert [n.split("=")[0] for n in names[22:]] == [f"multi{i:02d}" for i in range(18)]
    for label in names[22:]:
        used = _parents(label)
        assert 2 <= len(used) <= 4 and len(set(used)) == len(used) and set(used) <= set(FLASHES)
    np.testing.assert_array_equal(images[SINGLE.index("f08")], first.image)


@pytest.mark.parametrize("n_multi", [0, 3])
def test_number_of_images_is_22_plus_n_multi(n_multi):
    images, shadows, _, names, _ = subject_lightings(2, n_multi=n_multi, resolution=41)
    assert len(images) == len(shadows) == len(names) == 22 + n_multi


def test_multi_light_images_are_ambient_plus_weighted_flashes(lightings):
    """``I = A + Σ w_k (I_k − A)`` with weights from 2-4 uniform draws in [0.2, 1], normalised:
    the weights solved from the images are positive, sum to 1 and reproduce the image exactly."""
    images, _, _, names, _ = lightings
    amb = images[SINGLE.index(RIG.ambient)].ravel()
    for i, label in enumerate(names[22:], start=22):
        used = _parents(label)
        basis = np.stack([images[SINGLE.index(n)].ravel() - amb for n in used], axis=1)
        w, *_ = np.linalg.lstsq(basis, images[i].ravel() - amb, rcond=None)
        k = len(used)
        np.testing.assert_allclose(amb + basis @ w, images[i].ravel(), atol=1e-9, err_msg=label)
        assert w.sum() == pytest.approx(1.0, abs=1e-9), label
        lo, hi = 0.2 / (0.2 + (k - 1) * 1.0), 1.0 / (1.0 + (k - 1) * 0.2)
        assert (w >= lo - 1e-9).all() and (w <= hi + 1e-9).all(), (label, w)


def test_multi_light_shadows_are_the_union_of_their_lights(lightings):
    _, shadows, _, names, _ = lightings
    assert not shadows[SINGLE.index(RIG.ambient)].any()  # no direct light, no cast shadow
    assert shadows[:22].any(axis=(1, 2)).sum() >= 15  # most flashes cast some shadow
    for i, label in enumerate(names[22:], start=22):
        union = np.logical_or.reduce([shadows[SINGLE.index(n)] for n in _parents(label)])
        np.testing.assert_array_equal(shadows[i], union, err_msg=label)


def test_albedo_is_given_exactly_on_the_face(lightings):
    _, _, albedo, _, first = lightings
    np.testing.assert_array_equal(np.isfinite(albedo), first.mask)
    face = albedo[first.mask]
    assert (face > 0).all() and (face < 1).all()


def test_lightings_are_reproducible_and_the_mixture_seed_changes_only_the_sums(lightings):
    images, _, _, names, _ = lightings
    again, _, _, names2, _ = subject_lightings(2, n_multi=18, resolution=41)
    np.testing.assert_array_equal(images, again)
    assert names == names2
    other, _, _, names3, _ = subject_lightings(2, n_multi=18, resolution=41, mix_seed=1)
    np.testing.assert_array_equal(other[:22], images[:22])
    assert names3[22:] != names[22:]


def test_paper_delighting_numbers():
    assert PAPER_DELIGHT["original"] == 24.55 and PAPER_DELIGHT["delit"] == 6.34
    assert PAPER_DELIGHT["ratio"] == pytest.approx(0.258, abs=5e-4)  # Sec. 5.1


@pytest.mark.slow
def test_fit_accuracy_one_row_per_image_close_to_the_truth(small_model):
    df = fit_accuracy(
        small_model, subjects=(0, 1), poses=("frontal",), illuminations=("f08", "f04")
    )
    assert list(zip(df["subject"], df["pose"], df["illumination"], strict=True)) == [
        (0, "frontal", "f08"),
        (0, "frontal", "f04"),
        (1, "frontal", "f08"),
        (1, "frontal", "f04"),
    ]
    for col in (
        "rotation_error",
        "rotation_sd",
        "ell_error",
        "ell_error_coef",
        "residual_rms",
        "used_share",
        "converged",
        "iterations",
        "fit_s",
    ):
        assert col in df.columns, col
    assert df["converged"].all()
    assert (df["rotation_error"] >= 0).all() and (df["rotation_error"] < 3.0).all()
    assert (df["ell_error"] < 0.15).all()  # scale-free irradiance error on the visible normals
    assert ((df["used_share"] > 0.5) & (df["used_share"] <= 1)).all()


@pytest.mark.slow
def test_fit_accuracy_landmark_noise_depends_only_on_the_image(small_model):
    kw = {"subjects": (0,), "poses": ("frontal",), "landmark_noise": 2.0}
    alone = fit_accuracy(small_model, illuminations=("f08",), **kw)
    after = fit_accuracy(small_model, illuminations=("f04", "f08"), **kw)
    row = after[after["illumination"] == "f08"].iloc[0]
    assert row["rotation_error"] == alone.iloc[0]["rotation_error"]
