"""Alignment anchors of a fitted pose (shbmm.fitting.anchors)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from shbmm.fitting.anchors import anchor_groups, anchor_points
from shbmm.fitting.pose import PoseShape
from shbmm.geometry.camera import rotation_matrix


def test_anchors_are_the_group_means_of_the_projected_fitted_shape(small_model):
    rng = np.random.default_rng(0)
    pose = PoseShape(
        scale=1.3,
        rotation=rotation_matrix(25.0, -8.0),
        t2d=np.array([60.0, 70.0]),
        alpha=rng.normal(size=6) * 5,
        residual_rms=0.0,
        n_used=10,
        iterations=1,
        converged=True,
    )
    uv = pose.screen(small_model)[:, :2]
    want = np.stack([uv[g].mean(0) for g in anchor_groups(small_model.mesh)])
    got = anchor_points(pose, small_model)
    assert got.shape == (3, 2) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, atol=1e-4)
    names = small_model.mesh.landmarks
    assert [list(g) for g in anchor_groups(small_model.mesh)] == [
        [names["ps_r"]],
        [names["ps_l"]],
        [names["sto"]],
    ]


def test_no_pose_gives_nan_and_a_mesh_without_eyes_is_refused(small_model):
    assert np.isnan(anchor_points(None, small_model)).all()
    unposed = PoseShape(
        scale=np.nan,
        rotation=np.eye(3),
        t2d=np.zeros(2),
        alpha=np.zeros(0),
        residual_rms=np.nan,
        n_used=0,
        iterations=0,
        converged=False,
    )
    assert np.isnan(anchor_points(unposed, small_model)).all()
    ibug = SimpleNamespace(landmarks={f"ib{i:02d}": i for i in range(1, 69)})
    assert [len(g) for g in anchor_groups(ibug)] == [6, 6, 8]
    with pytest.raises(ValueError, match="no eye and mouth landmarks"):
        anchor_groups(SimpleNamespace(landmarks={"n": 0}))
