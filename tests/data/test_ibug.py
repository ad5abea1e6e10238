"""iBUG 68-point and dlib 5-point landmarks: files, the vertex correspondence, the fits."""

import numpy as np
import pytest

from shbmm.data.ibug import (
    DLIB5_IN_IBUG68,
    IBUG68_CANONICAL,
    IBUG68_NAMES,
    ibug_vertices,
    landmark_model,
    read_ibug_csv,
    read_pts,
    to_ibug68,
)
from shbmm.data.synthetic import render_subject
from shbmm.fitting.fit import fit_image, lighting_error
from shbmm.fitting.pose import rotation_error
from shbmm.geometry.mesh import CANONICAL_LANDMARKS, face_mesh
from shbmm.scene.rigs import get_rig


def test_68_distinct_front_vertices_mirrored_left_right():
    mesh = face_mesh(113)
    idx = ibug_vertices(mesh)
    assert len(set(idx.tolist())) == 68 and (np.abs(mesh.phi[idx]) < np.pi / 2).all()
    # the layout is left-right symmetric: point i mirrors a known partner (iBUG numbering)
    mirror = {0: 16, 17: 26, 36: 45, 39: 42, 31: 35, 48: 54, 8: 8, 30: 30, 33: 33}
    for a, b in mirror.items():
        assert IBUG68_CANONICAL[a] == pytest.approx(IBUG68_CANONICAL[b] * [-1, 1])
    # the subject's right (image left, -x) comes first, as iBUG numbers it
    assert IBUG68_CANONICAL[0, 0] < 0 and IBUG68_CANONICAL[36, 0] < 0
    # points that are anthropometric landmarks sit on the same vertices as those
    same = {
        36: "ex_r",
        39: "en_r",
        42: "en_l",
        45: "ex_l",
        30: "prn",
        33: "sn",
        48: "ch_r",
        54: "ch_l",
        51: "ls",
        57: "li",
        8: "me",
    }
    for i, name in same.items():
        assert idx[i] == mesh.landmarks[name], (i, name)
        assert tuple(IBUG68_CANONICAL[i]) == CANONICAL_LANDMARKS[name]


def test_landmark_model_swaps_the_set_and_the_hash(small_model):
    m = landmark_model(small_model, "ibug68")
    assert m.mesh.landmark_names == list(IBUG68_NAMES) and m.hash != small_model.hash
    assert np.array_equal(m.mesh.landmark_vertices, ibug_vertices(small_model.mesh))
    assert np.array_equal(m.mesh.triangles, small_model.mesh.triangles)
    assert landmark_model(small_model, "shbmm") is small_model and landmark_model(m) is m
    with pytest.raises(ValueError, match="landmark_set: expected one of"):
        landmark_model(small_model, "ibug5")


def _pts(path, pts):
    body = "\n".join(f"{x} {y}" for x, y in pts)
    path.write_text(f"version: 1\nn_points: {len(pts)}\n{{\n{body}\n}}\n")
    return path


def test_pts_68_and_5_points_and_origin(tmp_path):
    pts = np.arange(136, dtype=float).reshape(68, 2)
    assert np.array_equal(read_pts(_pts(tmp_path / "a.pts", pts)), pts)
    assert np.array_equal(read_pts(tmp_path / "a.pts", origin=1), pts - 1)
    five = np.arange(10, dtype=float).reshape(5, 2)
    got = read_pts(_pts(tmp_path / "b.pts", five))
    assert np.array_equal(got[list(DLIB5_IN_IBUG68)], five)
    assert np.isnan(np.delete(got, list(DLIB5_IN_IBUG68), axis=0)).all()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x y\n", "expected a .pts file"),
        ("version: 1\nn_points: 3\n{\n1 2\n3 4\n}\n", "n_points: says 3, the file has 2 lines"),
        ("version: 1\nn_points: 2\n{\n1 2\n3 four\n}\n", "points: expected lines of two numbers"),
        ("version: 1\nn_points: 3\n{\n1 2\n3 4\n5 6\n}\n", "expected 68 .iBUG. or 5 .dlib. points"),
    ],
)
def test_pts_errors_name_the_file(tmp_path, text, message):
    (tmp_path / "x.pts").write_text(text)
    with pytest.raises(ValueError, match=message) as exc:
        read_pts(tmp_path / "x.pts")
    assert "x.pts" in str(exc.value)
    with pytest.raises(ValueError, match="not found"):
        read_pts(tmp_path / "none.pts")


def test_csv_of_68_points_by_image(tmp_path):
    pts = np.random.default_rng(0).uniform(0, 100, (68, 2))
    cols = {f"{c}{i}": [pts[i, j], pts[i, j] + 1] for i in range(68) for j, c in enumerate("xy")}
    import pandas as pd

    pd.DataFrame({"path": ["a.png", "b.png"]} | cols).to_csv(tmp_path / "lm.csv", index=False)
    assert np.allclose(read_ibug_csv(tmp_path / "lm.csv", image="a.png"), pts)
    assert np.allclose(read_ibug_csv(tmp_path / "lm.csv", image="dir/b.png"), pts + 1)
    pd.DataFrame({"x0": ["a"], "y0": [1]}).to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(ValueError, match="missing"):
        read_ibug_csv(tmp_path / "bad.csv")
    with pytest.raises(ValueError, match="expected 68"):
        to_ibug68(np.zeros((7, 2)))


_FITS: dict = {}


def _fit(model, pose, set_name):
    """Fit subject 0 (frontal flash) from its own, its 68 or its 5 points, projected from the
    mesh the image was rendered with; (rotation error, lighting error, rotation_sd)."""
    key = (model.hash, pose, set_name)
    if key not in _FITS:
        _FITS[key] = _fit_once(model, pose, set_name)
    return _FITS[key]


def _fit_once(model, pose, set_name):
    rig = get_rig("pie")
    r = render_subject(0, rig, pose, ["f08"], resolution=model.resolution)[0]
    g = r.geometry
    m, lm = model, r.landmarks
    if set_name != "shbmm":
        m = landmark_model(model)
        idx = m.mesh.landmark_vertices
        lm = np.where(g.visible[idx, None], g.screen[idx, :2], np.nan)
        if set_name == "dlib5":
            lm[np.setdiff1d(np.arange(68), DLIB5_IN_IBUG68)] = np.nan
    f = fit_image(r.image, lm, m)
    ell = lighting_error(f.ell, r.ell, normals=g.normals_cam[f.visible])[0]
    return rotation_error(f.rotation, rig.rotation(pose)), ell, f.pose.rotation_sd, f.converged


@pytest.mark.parametrize("pose", ["frontal", "side"])
def test_68_points_recover_pose_and_light_as_well_as_the_models_own(default_model, pose):
    own = _fit(default_model, pose, "shbmm")
    ib = _fit(default_model, pose, "ibug68")
    assert own[3] and ib[3]
    assert ib[0] < own[0] + 1.0 and ib[1] < own[1] + 0.02  # degrees; relative irradiance


def test_five_points_are_accepted_with_their_larger_uncertainty(default_model):
    ib = _fit(default_model, "frontal", "ibug68")
    five = _fit(default_model, "frontal", "dlib5")
    assert five[3] and np.isfinite(five[2]) and five[2] > 2 * ib[2]
    assert five[0] < 3 * five[2]  # the error is within what the fit says it can be


@pytest.mark.slow
def test_fit_command_takes_a_pts_file(tmp_path, small_model, capsys):
    from shbmm._util.io import write_png
    from shbmm.cli import main

    r = render_subject(2, get_rig("pie"), "frontal", ["f08"], resolution=small_model.resolution)[0]
    idx = ibug_vertices(small_model.mesh)
    pts = r.geometry.screen[idx, :2]
    write_png(tmp_path / "face.png", r.image)
    body = "\n".join(f"{x:.3f} {y:.3f}" for x, y in pts)
    (tmp_path / "face.pts").write_text(f"version: 1\nn_points: 68\n{{\n{body}\n}}\n")
    model = small_model.save(tmp_path / "m.npz")
    assert (
        main(
            [
                "fit",
                str(tmp_path / "face.png"),
                "--landmarks",
                str(tmp_path / "face.pts"),
                "--model",
                str(model),
                "--out",
                str(tmp_path / "fit"),
            ]
        )
        == 0
    )
    with np.load(tmp_path / "fit" / "fit.npz") as z:
        assert bool(z["converged"]) and 0 < z["rotation_sd"] < 3
        assert rotation_error(z["rotation"], np.eye(3)) < 2.0
    (tmp_path / "bad.pts").write_text("version: 1\nn_points: 7\n{\n}\n")
    assert (
        main(
            [
                "fit",
                str(tmp_path / "face.png"),
                "--landmarks",
                str(tmp_path / "bad.pts"),
                "--model",
                str(model),
                "--out",
                str(tmp_path / "fit2"),
            ]
        )
        == 2
    )
    assert "bad.pts: n_points: says 7" in capsys.readouterr().err
