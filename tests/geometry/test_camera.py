import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shbmm.geometry.camera import Camera, angles_from_rotation, project, rotation_matrix, to_screen

angles = st.floats(-80, 80)


def test_positive_yaw_turns_face_to_camera_left():
    nose = np.array([0.0, 0.0, 20.0])
    assert (rotation_matrix(yaw=30) @ nose)[0] < 0  # toward image left (-x)
    assert (rotation_matrix(yaw=-30) @ nose)[0] > 0


def test_positive_pitch_tilts_face_up_and_roll_turns_x_toward_y():
    nose = np.array([0.0, 0.0, 1.0])
    assert (rotation_matrix(pitch=20) @ nose)[1] > 0
    assert (rotation_matrix(roll=90) @ np.array([1.0, 0, 0])) == pytest.approx([0, 1, 0], abs=1e-12)


@given(angles, angles, angles)
def test_rotation_is_proper_and_angles_round_trip(yaw, pitch, roll):
    R = rotation_matrix(yaw, pitch, roll)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(angles_from_rotation(R), (yaw, pitch, roll), atol=1e-7)


def test_projection_image_axes_and_depth():
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 10.0, 0], [0, 0, 10.0]])
    s = to_screen(pts, scale=2.0, rotation=np.eye(3), t2d=(50, 60))
    assert s[0] == pytest.approx([50, 60, 0])
    assert s[1] == pytest.approx([70, 60, 0])  # +x -> image right
    assert s[2] == pytest.approx([50, 40, 0])  # +y -> up the image (v decreases)
    assert s[3][2] == pytest.approx(20)  # toward the camera -> larger depth
    assert project(pts, scale=2.0, rotation=np.eye(3), t2d=(50, 60)).shape == (4, 2)


def test_camera_centres_the_default_face(face):
    cam = Camera()
    uv = cam.screen(face.vertices)
    h, w = cam.shape
    assert uv[:, 0].min() > 0 and uv[:, 0].max() < w - 1
    assert uv[:, 1].min() > -2 and uv[:, 1].max() < h - 1


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="points"):
        to_screen(np.zeros((3, 2)), scale=1.0, rotation=np.eye(3), t2d=(0, 0))
    with pytest.raises(ValueError, match="scale"):
        to_screen(np.zeros((3, 3)), scale=0.0, rotation=np.eye(3), t2d=(0, 0))
    with pytest.raises(ValueError, match="R"):
        angles_from_rotation(np.eye(2))
