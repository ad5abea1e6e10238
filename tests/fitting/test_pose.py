"""Pose and shape from landmarks (shbmm.fitting.pose), against the truth of synthetic scenes.

Measured on this scene (30-exemplar model, mesh 61, subjects 0-4, 128 px images at 0.58 px/mm):
with exact landmarks the rotation error is 0.3-1.2° frontal, 1.1-3.0° side (yaw 30), 0.3-1.7°
profile (yaw 60) and 0.7-1.6° for yaw -20 / pitch 10 / roll 5; the subject's shape is not in
the model, and depth trades against yaw. With the subject's own shape the pose is exact. The
thresholds below leave a margin over those figures.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shbmm.fitting.pose import _affine_pose, fit_pose_shape, rotation_error
from shbmm.geometry.camera import Camera, to_screen
from shbmm.model import build_model
from shbmm.scene.faces import make_face
from shbmm.scene.render import prepare, render_rig, rig_camera
from shbmm.scene.rigs import get_rig

RES = 61
SUBJECTS = range(5)
CAMERAS = {
    "frontal": Camera(yaw=0.0),
    "side": Camera(yaw=30.0),
    "profile": Camera(yaw=60.0),
    "tilted": Camera(yaw=-20.0, pitch=10.0, roll=5.0),
}


@pytest.fixture(scope="module")
def model():
    return build_model(30, resolution=RES)


@pytest.fixture(scope="module")
def faces():
    return {s: make_face(s, resolution=RES) for s in SUBJECTS}


@pytest.fixture(scope="module")
def landmarks(faces):
    """(subject, camera name) -> (L, 2) true landmarks, NaN where hidden."""
    return {(s, k): prepare(f, c).landmarks for s, f in faces.items() for k, c in CAMERAS.items()}


def front_error(model, shape, face):
    """RMS vertex distance (mm) on the front of the face after the best similarity transform."""
    v = np.abs(model.mesh.phi) < 1.0
    a, b = shape[v] - shape[v].mean(0), face.vertices[v] - face.vertices[v].mean(0)
    u, s, vt = np.linalg.svd(a.T @ b)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    k = np.trace(np.diag(s) @ d) / np.sum(a * a)
    return float(np.sqrt(np.mean(np.sum((k * a @ (u @ d @ vt) - b) ** 2, axis=1))))


@pytest.mark.parametrize("name", CAMERAS)
def test_pose_of_a_known_shape_is_exact(model, faces, landmarks, name):
    cam = CAMERAS[name]
    face = faces[1]
    own = dataclasses.replace(model, mean_shape=face.vertices)  # the subject is the mean
    fit = fit_pose_shape(landmarks[1, name], own, n_shape=0)
    assert fit.converged and fit.reason == ""
    assert fit.n_used == np.isfinite(landmarks[1, name]).all(1).sum() < 50
    assert rotation_error(fit.rotation, cam.rotation) < 1e-4
    assert fit.angles == pytest.approx((cam.yaw, cam.pitch, cam.roll), abs=1e-4)
    assert fit.scale == pytest.approx(cam.scale, rel=1e-7)
    assert fit.t2d == pytest.approx(cam.t2d, abs=1e-5)
    assert fit.residual_rms < 1e-6
    assert np.isnan(fit.cond) and fit.alpha.shape == (0,)


def test_rig_pose_and_sign_of_yaw(model, faces):
    """Landmarks of a PIE rendering give the rig's camera, yaw sign included."""
    rig = get_rig("pie")
    for pose in ("side", "profile"):
        rendering = render_rig(faces[0], rig, pose, "f08")
        fit = fit_pose_shape(rendering.landmarks, model)
        yaw = fit.angles[0]
        assert yaw == pytest.approx(rig_camera(rig, pose).yaw, abs=3.0)


@pytest.mark.parametrize("name", CAMERAS)
def test_unseen_subjects_exact_landmarks(model, faces, landmarks, name):
    cam = CAMERAS[name]
    errors = []
    for s, face in faces.items():
        x = landmarks[s, name]
        fit = fit_pose_shape(x, model)
        mean_only = fit_pose_shape(x, model, n_shape=0)
        assert fit.converged, fit.reason
        assert fit.iterations <= 10 and 1.0 <= fit.cond < 1e6
        errors.append(rotation_error(fit.rotation, cam.rotation))
        assert np.abs(fit.t2d - cam.t2d).max() < 2.0
        # Only f times the face size is observed: compare the imaged size of the landmarks.
        lm = model.mesh.landmark_vertices
        shape = model.shape(fit.alpha)
        size = fit.scale * np.linalg.norm(shape[lm] - shape[lm].mean(0))
        true_size = cam.scale * np.linalg.norm(face.vertices[lm] - face.vertices[lm].mean(0))
        assert size == pytest.approx(true_size, rel=0.03)
        assert fit.scale == pytest.approx(cam.scale, rel=0.10)
        # The shape parameters explain the landmarks and the face better than the mean does.
        assert fit.residual_rms < 0.75 * mean_only.residual_rms
        assert front_error(model, shape, face) < front_error(model, model.mean_shape, face)
    assert max(errors) < 3.5
    assert np.median(errors) < 2.0


def test_shape_parameters_improve_the_pose(model, landmarks):
    with_alpha, mean_only = [], []
    for (_, name), x in landmarks.items():
        R = CAMERAS[name].rotation
        with_alpha.append(rotation_error(fit_pose_shape(x, model).rotation, R))
        mean_only.append(rotation_error(fit_pose_shape(x, model, n_shape=0).rotation, R))
    assert np.mean(with_alpha) < 0.75 * np.mean(mean_only)


@pytest.mark.parametrize(("noise", "median_max", "p90_max"), [(1.0, 2.5, 5.0), (2.0, 4.5, 9.0)])
def test_noisy_landmarks(model, landmarks, noise, median_max, p90_max):
    rng = np.random.default_rng(int(noise))
    errors = []
    for (_, name), x in landmarks.items():
        for _ in range(2):
            noisy = x + noise * rng.standard_normal(x.shape)
            fit = fit_pose_shape(noisy, model, landmark_sigma=noise)
            assert fit.converged, fit.reason
            assert fit.residual_rms == pytest.approx(noise * np.sqrt(2), rel=0.5)
            errors.append(rotation_error(fit.rotation, CAMERAS[name].rotation))
    assert np.median(errors) < median_max
    assert np.percentile(errors, 90) < p90_max


def test_missing_landmarks_are_dropped(model, landmarks):
    rng = np.random.default_rng(7)
    for name in ("frontal", "tilted"):
        for s in SUBJECTS:
            x = landmarks[s, name].copy()
            x[rng.random(len(x)) < 0.3] = np.nan
            fit = fit_pose_shape(x, model)
            assert fit.converged, fit.reason
            assert fit.n_used == np.isfinite(x).all(1).sum()
            assert rotation_error(fit.rotation, CAMERAS[name].rotation) < 3.5


def test_too_few_landmarks_is_reported_not_raised(model, landmarks):
    x = np.full_like(landmarks[0, "frontal"], np.nan)
    x[:3] = landmarks[0, "frontal"][:3]
    fit = fit_pose_shape(x, model)
    assert not fit.converged and "3 usable" in fit.reason
    assert fit.n_used == 3 and np.isnan(fit.scale) and np.isnan(fit.rotation).all()
    with pytest.raises(ValueError, match="no pose"):
        fit.screen(model)
    assert "0 usable" in fit_pose_shape(np.full_like(x, np.nan), model).reason
    # Five landmarks on one model vertex give no 3D structure to fit.
    same = fit_pose_shape(landmarks[0, "frontal"][:5], model, landmark_vertices=np.zeros(5, int))
    assert not same.converged and "line" in same.reason


def test_iteration_limit_is_reported(model, landmarks):
    fit = fit_pose_shape(landmarks[2, "side"], model, max_iter=1, tol=0.0)
    assert not fit.converged and "max_iter" in fit.reason
    assert fit.iterations == 1 and np.isfinite(fit.scale)


def test_alternation_reaches_the_joint_minimum(model, landmarks):
    x = landmarks[0, "side"]
    joint = fit_pose_shape(x, model, tol=1e-12, max_iter=100)
    alt = fit_pose_shape(x, model, tol=1e-12, max_iter=3000, method="alternate")
    assert joint.converged and alt.converged and alt.iterations > 10 * joint.iterations
    assert rotation_error(alt.rotation, joint.rotation) < 0.01
    assert alt.alpha == pytest.approx(joint.alpha, abs=0.01 * model.shape_sigma.max())
    assert alt.residual_rms == pytest.approx(joint.residual_rms, rel=1e-3)


def test_screen_reproduces_the_fitted_landmarks(model, landmarks):
    x = landmarks[3, "tilted"]
    fit = fit_pose_shape(x, model)
    screen = fit.screen(model)
    assert screen.shape == (model.n_vertices, 3)
    ok = np.isfinite(x).all(1)
    d = screen[model.mesh.landmark_vertices[ok], :2] - x[ok]
    assert np.sqrt(np.mean(np.sum(d * d, axis=1))) == pytest.approx(fit.residual_rms, rel=1e-9)
    nose, ear = model.mesh.landmarks["prn"], model.mesh.landmarks["zy_l"]
    assert screen[nose, 2] > screen[ear, 2]  # depth: larger is nearer


def test_mirror_twin_candidates_have_opposite_yaw(model):
    flat = model.mean_shape[model.mesh.landmark_vertices] * [1.0, 1.0, 0.2]
    x = to_screen(flat, scale=0.6, rotation=Camera(yaw=25.0).rotation, t2d=(60, 70))[:, :2]
    (s1, R1, _), (s2, R2, _) = _affine_pose(x, flat)
    assert s1 == s2 == pytest.approx(0.6)
    for R in (R1, R2):
        assert R @ R.T == pytest.approx(np.eye(3), abs=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    yaws = sorted(np.rad2deg(np.arctan2(R[2, 0], R[2, 2])) for R in (R1, R2))
    assert yaws == pytest.approx([-25.0, 25.0], abs=0.05)


@settings(max_examples=30, deadline=None)
@given(
    yaw=st.floats(-70, 70),
    pitch=st.floats(-30, 30),
    roll=st.floats(-45, 45),
    scale=st.floats(0.2, 3.0),
    t=st.tuples(st.floats(-100, 300), st.floats(-100, 300)),
)
def test_mean_shape_in_any_pose_is_recovered_with_zero_alpha(model, yaw, pitch, roll, scale, t):
    cam = Camera(yaw=yaw, pitch=pitch, roll=roll, scale=scale, center=t)
    x = cam.screen(model.mean_shape)[model.mesh.landmark_vertices, :2]
    fit = fit_pose_shape(x, model)
    assert fit.converged
    assert rotation_error(fit.rotation, cam.rotation) < 1e-5
    assert fit.scale == pytest.approx(scale, rel=1e-7)
    assert fit.t2d == pytest.approx(t, abs=1e-5)
    assert np.abs(fit.alpha / model.shape_sigma).max() < 1e-6


def test_bad_input_names_the_argument(model, landmarks):
    x = landmarks[0, "frontal"]
    with pytest.raises(ValueError, match="landmarks"):
        fit_pose_shape(np.zeros((49, 3)), model)
    with pytest.raises(ValueError, match="landmarks"):
        fit_pose_shape([["a", "b"]], model)
    with pytest.raises(ValueError, match="landmark_vertices"):
        fit_pose_shape(x, model, landmark_vertices=model.mesh.landmark_vertices[:-1])
    with pytest.raises(ValueError, match="landmark_vertices"):
        fit_pose_shape(x, model, landmark_vertices=np.full(len(x), 10**9))
    with pytest.raises(ValueError, match="landmark_sigma"):
        fit_pose_shape(x, model, landmark_sigma=-1.0)
    with pytest.raises(ValueError, match="n_shape"):
        fit_pose_shape(x, model, n_shape=30)
    with pytest.raises(ValueError, match="max_iter"):
        fit_pose_shape(x, model, max_iter=0)
    with pytest.raises(ValueError, match="tol"):
        fit_pose_shape(x, model, tol=-1.0)
    with pytest.raises(ValueError, match="method"):
        fit_pose_shape(x, model, method="newton")


def test_rotation_sd_is_the_laplace_posterior_of_the_pose(model, landmarks):
    x = landmarks[0, "side"]
    one = fit_pose_shape(x, model, n_shape=0)
    two = fit_pose_shape(x, model, n_shape=0, landmark_sigma=2.0)
    # pose only: the Hessian scales as 1 / sigma^2, so the SD is linear in the landmark SD
    assert two.rotation_sd == pytest.approx(2.0 * one.rotation_sd, rel=1e-3)
    full = fit_pose_shape(x, model)
    assert full.rotation_sd > one.rotation_sd  # shape uncertainty widens the pose posterior
    fewer = x.copy()
    fewer[::2] = np.nan
    assert fit_pose_shape(fewer, model).rotation_sd > full.rotation_sd
    front = fit_pose_shape(landmarks[0, "frontal"], model)
    assert front.rotation_sd < full.rotation_sd


def test_rotation_sd_matches_the_spread_of_errors_over_the_prior(model):
    """Monte Carlo: shapes drawn from the model's own prior, 1 px landmark noise; the RMS
    rotation error over the draws should equal the SD the fits report (Laplace approximation)."""
    rng = np.random.default_rng(11)
    cam = Camera(yaw=30.0)
    ks = model.shape_basis.shape[1]
    lm = model.mesh.landmark_vertices
    err, sd = [], []
    for _ in range(60):
        alpha = rng.standard_normal(ks) * model.shape_sigma
        x = cam.screen(model.shape(alpha))[lm, :2] + rng.standard_normal((len(lm), 2))
        fit = fit_pose_shape(x, model)
        err.append(rotation_error(fit.rotation, cam.rotation))
        sd.append(fit.rotation_sd)
    ratio = np.sqrt(np.mean(np.square(err))) / np.median(sd)
    assert 0.7 < ratio < 1.35  # measured 0.94 (median SD 1.7 degrees)


# --- landmarks and poses no face gives (shbmm.fitting.plausibility) ------------------------


def _degenerate(x: np.ndarray, kind: str) -> np.ndarray:
    """Exact landmarks ``x`` (L, 2) spoiled the way bad files spoil them."""
    c = np.nanmean(x, axis=0)
    y = x.copy()
    if kind == "collinear":  # v typed as a function of u: every point on one line
        y[:, 1] = c[1] + 0.01 * (x[:, 0] - c[0])
    elif kind == "coincident":
        y[np.isfinite(x).all(1)] = c
    elif kind == "piled":  # missing landmarks written as 0, 0
        y[:20] = 0.0
    elif kind == "huge":
        y[5] = (1e300, -1e300)
    return y


@pytest.mark.parametrize(
    ("kind", "words"),
    [
        ("collinear", "lie on a line"),
        ("coincident", "all coincide"),
        ("piled", "20 of 49 landmarks at one position (0, 0)"),
        ("huge", "beyond ±1e+06 px"),
    ],
)
def test_degenerate_landmarks_are_refused_not_fitted(model, landmarks, kind, words):
    # before: collinear points "converged" at pitch -89.5°, the huge ones raised LinAlgError
    fit = fit_pose_shape(_degenerate(landmarks[0, "frontal"], kind), model)
    assert not fit.converged and words in fit.reason
    assert np.isnan(fit.scale) and np.isnan(fit.rotation).all()


ODD_VIEWS = {
    "pitch +75": (Camera(pitch=75.0), "implausible pitch +75.0°"),
    "pitch -70": (Camera(pitch=-70.0), "implausible pitch -70.0°"),
    "roll 90 (u and v exchanged)": (Camera(roll=90.0), "implausible roll +90.0°"),
    "roll 120": (Camera(yaw=10.0, roll=120.0), "implausible roll +120.0°"),
    "yaw 120 (facing away)": (Camera(yaw=120.0), "implausible yaw +120.0°"),
}


@pytest.mark.parametrize("name", ODD_VIEWS)
def test_a_pose_outside_the_plausible_ranges_is_not_converged(model, name):
    camera, words = ODD_VIEWS[name]
    x = camera.screen(model.mean_shape)[model.mesh.landmark_vertices, :2]
    fit = fit_pose_shape(x, model)  # before: converged, at the odd pose
    assert not fit.converged and fit.reason.startswith(words), fit.reason
    assert rotation_error(fit.rotation, camera.rotation) < 1e-3  # the pose is kept, flagged
    assert fit.scale > 0 and np.isfinite(fit.t2d).all()


@pytest.mark.parametrize("flip", ["u and v exchanged", "v upward"])
def test_landmarks_in_another_axis_convention_are_not_converged(model, landmarks, flip):
    x = landmarks[0, "frontal"]
    y = x[:, ::-1].copy() if flip == "u and v exchanged" else x * [1.0, -1.0] + [0.0, 127.0]
    fit = fit_pose_shape(y, model)  # before: converged with the face turned round (yaw ~180°)
    assert not fit.converged and fit.reason.startswith("implausible yaw"), fit.reason


def test_no_view_of_the_test_faces_is_anywhere_near_a_threshold(model, landmarks):
    from shbmm.fitting import plausibility as pl

    for (s, name), x in landmarks.items():
        ok = np.isfinite(x).all(1)
        xc = x[ok] - x[ok].mean(0)
        sv = np.linalg.svd(xc, compute_uv=False)
        assert sv[1] / sv[0] > 4 * pl.MIN_ASPECT, (s, name)  # measured 0.60-1.0
        assert np.sqrt(np.mean(np.sum(xc**2, 1))) > 10 * pl.MIN_SPREAD_PX
        assert pl.landmark_problem(x[ok]) == ""
        fit = fit_pose_shape(x, model)
        assert fit.converged and pl.pose_problem(fit.scale, fit.rotation) == "", (s, name)
        yaw, pitch, roll = fit.angles
        assert abs(yaw) < pl.MAX_YAW - 20 and abs(pitch) < pl.MAX_PITCH - 40
        assert abs(roll) < pl.MAX_ROLL - 40


_COORD = st.one_of(
    st.floats(-200, 400),
    st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1e300, -1e300, 1e7]),
)


@st.composite
def _landmark_sets(draw):
    """(49, 2) landmark arrays: random, structured (collinear, coincident, on a few points),
    with NaN rows, far outside or huge."""
    kind = draw(st.sampled_from(["elements", "random", "collinear", "coincident", "few", "far"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "elements":
        x = np.array(draw(st.lists(_COORD, min_size=98, max_size=98))).reshape(49, 2)
    elif kind == "random":
        x = rng.uniform(0, 128, (49, 2))
    elif kind == "collinear":
        t = rng.uniform(-50, 50, 49)
        d = rng.standard_normal(2)
        x = 64 + t[:, None] * d + draw(st.floats(0, 1e-3)) * rng.standard_normal((49, 2))
    elif kind == "coincident":
        x = np.tile(rng.uniform(0, 128, 2), (49, 1)) + draw(st.floats(0, 0.5)) * rng.random((49, 2))
    elif kind == "few":  # every landmark on one of k points
        k = draw(st.integers(1, 5))
        x = rng.uniform(0, 128, (k, 2))[rng.integers(0, k, 49)]
    else:
        x = rng.uniform(-1, 1, (49, 2)) * draw(st.sampled_from([1e4, 1e6, 1e9, 1e200]))
    nan_rows = draw(st.integers(0, 49))
    x[rng.permutation(49)[:nan_rows]] = np.nan
    return x


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(x=_landmark_sets())
def test_pose_fit_never_raises_and_never_converges_to_non_finite_or_odd_poses(model, x):
    fit = fit_pose_shape(x, model)
    if fit.converged:
        assert np.isfinite(fit.scale) and fit.scale > 0
        for v in (fit.rotation, fit.t2d, fit.alpha, fit.residual_rms):
            assert np.isfinite(v).all()
        yaw, pitch, roll = fit.angles  # MAX_YAW, MAX_PITCH, MAX_ROLL of fitting.plausibility
        assert abs(yaw) <= 95 and abs(pitch) <= 60 and abs(roll) <= 60
    else:
        assert fit.reason


# --- issue 26 §4: landmarks checked against the fitted face; SD relative to the face ---------


def _radius(x):
    """RMS radius (px) of the usable landmarks about their centroid."""
    x = x[np.isfinite(x).all(1)]
    return float(np.sqrt(np.mean(np.sum((x - x.mean(0)) ** 2, axis=1))))


@pytest.mark.parametrize("factor", [0.5, 2.0, 4.0])
def test_landmark_sigma_relative_to_the_face_gives_one_fit_at_every_resolution(
    model, landmarks, factor
):
    """Landmarks of the image resized by ``factor`` (pixel centres: u' = (u + 0.5) s - 0.5)
    give the same rotation and shape; with the SD in image pixels (None) they did not: the
    landmarks outweighed the shape prior 16 times more at 4x (measured 0.3-9° of rotation
    between 0.5x and 4x on the rigs)."""
    for name in ("side", "profile"):
        x = landmarks[0, name] + np.random.default_rng(3).normal(0, 1.0, (49, 2))
        y = (x + 0.5) * factor - 0.5
        one = fit_pose_shape(x, model, reference_scale=0.58)
        other = fit_pose_shape(y, model, reference_scale=0.58)
        assert rotation_error(one.rotation, other.rotation) < 1e-3, name
        np.testing.assert_allclose(other.alpha, one.alpha, atol=1e-4 * np.abs(one.alpha).max())
        assert other.scale == pytest.approx(factor * one.scale, rel=1e-6)
        assert other.landmark_sigma == pytest.approx(factor * one.landmark_sigma, rel=1e-6)
        assert one.landmark_sigma == pytest.approx(1.0, rel=0.15)  # the rigs' scale: as before
        absolute = fit_pose_shape(y, model)  # landmark_sigma in image pixels
        assert absolute.landmark_sigma == 1.0
        assert rotation_error(absolute.rotation, one.rotation) > 0.05, name


def test_correct_noisy_landmarks_are_not_refused_as_inconsistent(model, landmarks):
    """Up to 3 px of noise on every test face and camera (the rigs' 31-38 px radii): the
    largest residual measured 0.34 radii against the 0.4 of MAX_LANDMARK_OUTLIER."""
    rng = np.random.default_rng(26)
    for (s, name), x in landmarks.items():
        for noise in (0.0, 1.0, 2.0, 3.0):
            fit = fit_pose_shape(x + rng.normal(0, noise, x.shape), model, reference_scale=0.58)
            assert not fit.reason.startswith("inconsistent"), (s, name, noise, fit.reason)
            assert np.isfinite(fit.residuals[np.isfinite(x).all(1)]).all()


def test_one_grossly_misplaced_landmark_is_refused_with_its_row(model, landmarks):
    """One point moved by 30 % of the face's diameter (0.6 RMS radii) away from the face's
    centre: before, the fit converged and bent pose and shape toward it."""
    x = landmarks[1, "frontal"].copy()
    k = 12
    d = x[k] - np.nanmean(x, 0)
    x[k] += 0.6 * _radius(x) * d / np.linalg.norm(d)
    fit = fit_pose_shape(x, model, reference_scale=0.58)
    assert not fit.converged
    assert fit.reason.startswith(f"inconsistent with the image (landmark {k} lies"), fit.reason
    assert "RMS radius off the fitted face, at most 0.4" in fit.reason


def test_landmarks_in_another_order_are_refused_by_the_median_residual(model, landmarks):
    """Half of the rows exchanged among themselves (a mixed-up column order): no face the
    model makes reproduces most of them (median 0.5 radii; 0.13 at most for 3 px noise)."""
    x = landmarks[2, "frontal"].copy()
    rng = np.random.default_rng(1)
    rows = rng.permutation(len(x))[:25]
    x[rows] = x[rng.permutation(rows)]
    fit = fit_pose_shape(x, model, reference_scale=0.58)
    assert not fit.converged and fit.reason.startswith("inconsistent with the image (median")


def test_consistency_problem_is_relative_to_the_face_size():
    from shbmm.fitting.plausibility import MAX_LANDMARK_OUTLIER, consistency_problem

    x = np.random.default_rng(1).normal(0, 30.0, (20, 2))
    r = np.full(20, 1.0)
    r[5] = 1.01 * MAX_LANDMARK_OUTLIER * _radius(x)
    assert "landmark 5 lies" in consistency_problem(x, r)
    assert "landmark 5 lies" in consistency_problem(10 * x, 10 * r)  # any resolution
    r[5] = 0.99 * MAX_LANDMARK_OUTLIER * _radius(x)
    assert consistency_problem(x, r) == "" and consistency_problem(x, None) == ""
    x[3] = np.nan  # unused rows are left out
    assert consistency_problem(x, np.where(np.isfinite(x).all(1), r, np.nan)) == ""
