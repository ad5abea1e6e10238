"""The scene's two sizes (issue 11, model order): ``[render] image_size`` (square images of
another side, the scale in proportion) and ``[render] mesh`` (the mesh the faces are rendered
on, apart from the model's), through the renderer, the fit-cache keys and the runner; and a
coarse model fitted to a fine-mesh scene, against the truth."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

import shbmm.pipeline.fitcache as fitcache
from shbmm.data.synthetic import render_subject, synthetic_table
from shbmm.experiment.config import load_experiment
from shbmm.fitting.fit import FitSettings, fit_image, lighting_error
from shbmm.fitting.pose import rotation_error
from shbmm.geometry.mesh import face_mesh
from shbmm.pipeline.items import WorkItem
from shbmm.pipeline.runner import compute_features
from shbmm.scene.faces import make_face
from shbmm.scene.render import RenderOptions, prepare, render_rig, rig_camera
from shbmm.scene.rigs import get_rig

IDEAL = RenderOptions.ideal()


# --- the rig's images at another size ------------------------------------------------------
def test_a_resized_rig_keeps_the_face_at_the_same_share_of_the_frame():
    """Pixel centres at integers: a side k times the rig's maps (u, v) to (u + ½) k − ½, so
    every landmark lands exactly there, and the face covers the same share of the frame."""
    pie, face = get_rig("pie"), make_face(0, resolution=41)
    assert pie.resized(128) is pie and RenderOptions(image_size=128).sized(pie) is pie
    assert RenderOptions().sized(pie) is pie
    full = prepare(face, rig_camera(pie, "side"))
    for side in (32, 64, 200):
        rig = RenderOptions(image_size=side).sized(pie)
        assert rig.shape == (side, side) and rig.scale == pytest.approx(0.58 * side / 128)
        assert rig.poses == pie.poses and rig.illuminations == pie.illuminations
        small = prepare(face, rig_camera(rig, "side"))
        k = side / 128
        np.testing.assert_allclose(small.landmarks, (full.landmarks + 0.5) * k - 0.5, atol=1e-9)
        assert small.raster.mask.mean() == pytest.approx(full.raster.mask.mean(), abs=0.01)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("image_size", 8, "image_size: expected an integer from 16 to 1024 or None, got 8"),
        ("image_size", 2048, "image_size: expected an integer from 16 to 1024 or None, got 2048"),
        ("image_size", 64.0, "image_size: expected an integer from 16 to 1024 or None, got 64.0"),
        ("mesh", True, "mesh: expected an integer >= 16 or None, got True (bool)"),
        ("mesh", 15, "mesh: expected an integer >= 16 or None, got 15"),
    ],
)
def test_the_sizes_are_checked(field, value, message):
    with pytest.raises(ValueError) as err:
        RenderOptions(**{field: value})
    assert message in str(err.value)


EXP = """name = "e"
protocol = "p.toml"
recognizers = ["beta-nn/cosine"]
[model]
exemplars = 12
resolution = 41
{extra}
"""
SYNTH = (
    'name = "p"\ndataset = "synthetic-pie"\n[subjects]\ncount = 2\n[gallery]\n'
    'illumination = "f08"\n'
)
DISK = (
    'name = "p"\ndataset = "yaleb-folder"\n[data]\npath = "CY"\nlandmarks = "pts"\n'
    '[gallery]\nillumination = "A+000E+00"\n[cells]\ncols = ["subset"]\n'
)


@pytest.mark.parametrize(
    "protocol, extra, message",
    [
        (
            SYNTH,
            "[render]\nimage_size = 8",
            "e.toml: render.image_size: expected an integer from 16 to 1024 or None, got 8",
        ),
        (
            SYNTH,
            '[render]\nmesh = "fine"',
            "e.toml: render.mesh: expected an integer >= 16 or None",
        ),
        (
            SYNTH,
            "[render]\nmesh = 113\n[oracle]\npose = true",
            "e.toml: render.mesh: oracle fits take the truth on the model's own mesh (41 columns)",
        ),
        (
            DISK,
            "[render]\nimage_size = 64",
            "e.toml: render.image_size: sets how synthetic faces "
            "are rendered; the protocol's dataset 'yaleb-folder' is images on disk",
        ),
        (DISK, "[render]\nmesh = 41", "e.toml: render.mesh: sets how synthetic faces"),
    ],
)
def test_bad_sizes_in_an_experiment_file_are_one_line(tmp_path, protocol, extra, message):
    (tmp_path / "p.toml").write_text(protocol)
    (tmp_path / "e.toml").write_text(EXP.format(extra=extra))
    for name in ("A+000E+00", "A+005E+10"):  # a Yale-B folder holding two images
        (tmp_path / "CY" / "yaleB01").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(tmp_path / "CY" / "yaleB01" / f"yaleB01_P00{name}.pgm"),
            np.zeros((16, 16), np.uint8),
        )
    with pytest.raises(ValueError) as err:
        load_experiment(tmp_path / "e.toml")
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_sweep_of_the_image_size_of_images_on_disk_is_refused(tmp_path):
    from shbmm.studies.modelorder import load_model_sweep

    (tmp_path / "p.toml").write_text(DISK)
    (tmp_path / "CY" / "yaleB01").mkdir(parents=True)
    cv2.imwrite(
        str(tmp_path / "CY" / "yaleB01" / "yaleB01_P00A+000E+00.pgm"), np.zeros((16, 16), np.uint8)
    )
    (tmp_path / "s.toml").write_text(EXP.format(extra="[sweep]\nimage = [32]"))
    with pytest.raises(ValueError) as err:
        load_model_sweep(tmp_path / "s.toml")
    assert str(err.value) == (
        f"{tmp_path / 's.toml'}: sweep.image: sets how synthetic faces are "
        "rendered; the protocol's dataset 'yaleb-folder' is images on disk"
    )


# --- fit-cache keys -------------------------------------------------------------------------
def _keys(options, resolution, *, rig="pie", h="a" * 64):
    rows = (
        {"kind": "single", "illumination": "f05"},
        {"kind": "multi", "parents": ("f05", "f08"), "weights": (0.6, 0.4)},
    )
    item = WorkItem(3, "frontal", rig, ("f05", "f08"), rows)
    model = SimpleNamespace(resolution=resolution, hash=h)
    keys, store = fitcache.lookup(item, model, FitSettings(), options, None, {"render": "r"})
    assert store is None
    return keys


def test_keys_name_the_images_size_and_the_scenes_mesh():
    base = _keys(RenderOptions(), 41)
    # what changes nothing keeps the key: the rig's own size, the model's own mesh
    assert _keys(RenderOptions(image_size=128), 41) == base
    assert _keys(RenderOptions(mesh=41), 41) == base
    # the recipe names the mesh the face is rendered on, whichever model fits it
    assert _keys(RenderOptions(mesh=113), 41) == _keys(RenderOptions(), 113) != base
    others = [_keys(RenderOptions(image_size=s), 41) for s in (32, 64, 127)]
    assert len({tuple(k) for k in [base, *others]}) == 4
    assert all(len(set(k)) == 2 for k in others)  # single and multi-light apart


# --- the runner -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sized(small_model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sized")
    path = small_model.save(tmp / "model.npz")
    table = synthetic_table("pie", [5], poses=["side"], illuminations=["f01", "f08"])
    return table, path, tmp / "cache"


@pytest.mark.parametrize(
    "options, resolution, side",
    [
        (RenderOptions(image_size=32), 41, 32),
        (RenderOptions(mesh=57), 57, 128),
    ],
)
def test_the_runner_fits_the_images_of_that_size_and_mesh(sized, options, resolution, side):
    """The entries hold the images rendered at that side on that mesh (the renderer's own,
    fitted by the 41-column model), stored under their own keys and read back warm."""
    table, path, cache = sized
    cold = compute_features(table, path, options=options, cache=cache)
    rig = options.sized(get_rig("pie"))
    want = render_subject(5, rig, "side", ["f01", "f08"], options=options, resolution=resolution)
    np.testing.assert_array_equal(cold.raw, np.stack([r.image.ravel() for r in want]))
    assert cold.raw.shape == (2, side * side) and cold.converged.all()
    warm = compute_features(table, path, options=options, cache=cache)
    assert warm.cached.all() and warm.keys == cold.keys
    np.testing.assert_array_equal(warm.beta, cold.beta)
    plain = compute_features(table, path, cache=cache)
    assert not set(plain.keys) & set(cold.keys)


# --- a coarse model on a fine-mesh scene, against the truth ---------------------------------
def _fits(model, subject, pose, resolution, lights=("f08", "f12"), landmarks=None):
    pie = get_rig("pie")
    face = make_face(subject, resolution=resolution)
    geom = prepare(face, rig_camera(pie, pose))
    lm = geom.landmarks if landmarks is None else landmarks(geom)
    out = []
    for ill in lights:
        r = render_rig(face, pie, pose, ill, options=IDEAL, geometry=geom)
        fit = fit_image(r.image, lm, model)
        light = lighting_error(fit.ell, r.ell, normals=geom.normals_cam[geom.visible])[0]
        out.append((rotation_error(fit.rotation, pie.rotation(pose)), light, fit.converged))
    return out


def test_a_coarse_model_fits_a_fine_mesh_scene(small_model):
    """The 41-column model on faces rendered on the 113-column mesh (what the model-order
    sweep's resolution axis now does): its own vertices are sampled and its own visibility
    computed, so frontal and side fits stay within 3 degrees and 0.1 of the light (measured:
    at most 1.7 degrees, 0.085), no worse than on the model's own mesh by more than 0.02."""
    for s in (0, 1):
        for pose in ("frontal", "side"):
            fine, own = _fits(small_model, s, pose, 113), _fits(small_model, s, pose, 41)
            for (rot, light, ok), (_, own_light, _) in zip(fine, own, strict=True):
                assert ok and rot < 3.0 and light < 0.1 and light < own_light + 0.02


def test_in_profile_a_coarse_models_error_is_its_landmark_vertices(small_model):
    """A mesh's landmarks are its vertices nearest the canonical points, so the 41-column
    model's lie up to 3 mm (1.5 mm on average) from the fine scene's. In profile that turns
    the fitted head by 6-12 degrees (3-5 on the model's own mesh). Given the fine scene's
    projections of the points the coarse model calls its landmarks, the same fit is back
    under 5 degrees: the error is the landmark definitions, not the sampling or visibility."""
    coarse, fine = face_mesh(41), face_mesh(113)
    ours = coarse.uv[coarse.landmark_vertices]
    d = np.linalg.norm(ours - fine.uv[fine.landmark_vertices], axis=1)
    assert 1.0 < d.mean() < 2.0 and d.max() < 3.1  # mm
    near = ((fine.uv[None] - ours[:, None]) ** 2).sum(-1).argmin(1)

    def theirs(geom):
        lm = geom.screen[near, :2].copy()
        lm[~geom.visible[near]] = np.nan
        return lm

    for s in (0, 1):
        plain = _fits(small_model, s, "profile", 113, lights=("f08",))[0][0]
        given = _fits(small_model, s, "profile", 113, lights=("f08",), landmarks=theirs)[0][0]
        assert plain > 5.0 and given < 5.0 and given < 0.6 * plain


def test_an_oracle_fit_refuses_a_scene_mesh_other_than_the_models(sized):
    """The oracle's truth (vertices, own basis) is the render's face, so its mesh must be the
    model's: compute_features called directly says so before rendering anything."""
    from shbmm.fitting.oracle import Oracles

    table, path, _ = sized
    with pytest.raises(ValueError) as err:
        compute_features(table, path, options=RenderOptions(mesh=57), oracles=Oracles(pose=True))
    assert str(err.value) == (
        "render.mesh: oracle fits take the truth on the model's own mesh (41 columns), got 57"
    )
