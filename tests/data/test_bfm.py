"""Basel Face Model import: fixture files in the 2009 .mat and 2017 .h5 layouts, written here
from synthetic exemplar faces; the SHBMM built from faces sampled from them fits an image."""

import numpy as np
import pytest
from scipy.io import savemat

from shbmm.data.bfm import bfm_exemplar_vectors, build_bfm_model, read_bfm, sample_faces
from shbmm.data.ibug import ibug_vertices
from shbmm.data.synthetic import render_subject
from shbmm.fitting.fit import fit_image, lighting_error
from shbmm.fitting.pose import rotation_error
from shbmm.geometry.mesh import face_mesh, vertex_normals
from shbmm.model import load_model, pca
from shbmm.scene.faces import EXEMPLAR, make_face
from shbmm.scene.rigs import get_rig

RES = 41


@pytest.fixture(scope="module")
def linear_model():
    """Shape (mm) and grey albedo PCA of 16 synthetic exemplars, as a BFM would hold them."""
    faces = [make_face(s, namespace=EXEMPLAR, resolution=RES) for s in range(16)]
    s_mean, s_basis, s_sd = pca(np.stack([f.vertices.ravel() for f in faces]))
    a_mean, a_basis, a_sd = pca(np.stack([f.albedo for f in faces]))
    # RGB colour with equal channels: an orthonormal basis of the repeated albedo basis
    c_mean = np.repeat(a_mean, 3)
    c_basis = np.repeat(a_basis, 3, axis=0) / np.sqrt(3)
    return {
        "s": (s_mean, s_basis, s_sd),
        "c": (c_mean, c_basis, a_sd * np.sqrt(3)),
        "tris": face_mesh(RES).triangles.astype(np.int64),
    }


def write_2009(path, lin, *, flip=False):
    (sm, sb, ss), (cm, cb, cs) = lin["s"], lin["c"]
    tl = lin["tris"][:, ::-1] if flip else lin["tris"]
    savemat(
        path,
        {
            "shapeMU": (sm * 1e3)[:, None],
            "shapePC": sb * 1e3,
            "shapeEV": (ss * 1e3)[:, None],
            "texMU": (cm * 255)[:, None],
            "texPC": cb * 255,
            "texEV": (cs * 255)[:, None],
            "tl": (tl + 1).astype(np.float64),
        },
    )
    return path


def write_2017(path, lin):
    h5py = pytest.importorskip("h5py")
    (sm, sb, ss), (cm, cb, cs) = lin["s"], lin["c"]
    with h5py.File(path, "w") as f:
        for group, (m, b, s) in (("shape", (sm, sb, ss)), ("color", (cm, cb, cs))):
            f[f"{group}/model/mean"] = m.astype(np.float32)
            f[f"{group}/model/pcaBasis"] = b.astype(np.float32)
            f[f"{group}/model/pcaVariance"] = (s**2).astype(np.float32)
            f[f"{group}/representer/points"] = m.reshape(-1, 3).T.astype(np.float32)
        f["shape/representer/cells"] = lin["tris"].T.astype(np.uint32)
    return path


def test_2009_and_2017_layouts_read_the_same_model(linear_model, tmp_path):
    a = read_bfm(write_2009(tmp_path / "01_MorphableModel.mat", linear_model))
    b = read_bfm(write_2017(tmp_path / "model2017-1_bfm_nomouth.h5", linear_model))
    s_mean, _, s_sd = linear_model["s"]
    assert a.version == "2009" and b.version == "2017"
    assert np.allclose(a.shape_mean.ravel(), s_mean) and np.allclose(a.shape_sd, s_sd)  # µm -> mm
    for k in ("shape_mean", "shape_basis", "shape_sd", "color_mean", "color_basis", "color_sd"):
        assert np.allclose(getattr(a, k), getattr(b, k), rtol=1e-4, atol=1e-4), k
    assert np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(a.triangles, face_mesh(RES).triangles)  # tl counted from 1
    flipped = read_bfm(write_2009(tmp_path / "flip.mat", linear_model, flip=True))
    assert np.array_equal(flipped.triangles, a.triangles)  # wound inward: turned back


@pytest.mark.slow
def test_sampled_faces_follow_the_files_statistics(linear_model, tmp_path):
    bfm = read_bfm(write_2009(tmp_path / "m.mat", linear_model))
    shapes, albedo = sample_faces(bfm, 3000, seed=1)
    coord_sd = np.sqrt((bfm.shape_basis**2) @ bfm.shape_sd**2).reshape(-1, 3)
    assert (np.abs(shapes.mean(0) - bfm.shape_mean) < 4.5 * coord_sd / np.sqrt(3000)).all()
    coef = (shapes.reshape(3000, -1) - bfm.shape_mean.ravel()) @ bfm.shape_basis[:, :3]
    assert coef.std(0) == pytest.approx(bfm.shape_sd[:3], rel=0.06)
    assert np.allclose(albedo.mean(0), linear_model["c"][0][::3], atol=0.01)
    # the SH-basis vectors are albedo x Y(normals) of each sampled shape, as for synthetic faces
    _, shbs = bfm_exemplar_vectors(bfm, 3, seed=2)
    s3, a3 = sample_faces(bfm, 3, seed=2)
    n = vertex_normals(s3[1], bfm.triangles)
    assert np.allclose(shbs[1].reshape(-1, 9)[:, 1], a3[1] * 0.488603 * n[:, 2], atol=1e-6)


@pytest.mark.slow
def test_a_model_built_from_bfm_faces_fits_an_image(linear_model, tmp_path):
    path = write_2009(tmp_path / "m.mat", linear_model)
    model = build_bfm_model(path, 16, landmarks=ibug_vertices(face_mesh(RES)), seed=0)
    assert model.mesh.landmark_names[0] == "ib01" and model.resolution == 0
    assert model.provenance["bfm"]["version"] == "2009"
    back = load_model(model.save(tmp_path / "bfm.npz"))
    assert back.hash == model.hash and np.array_equal(back.triangles, model.triangles)
    rig = get_rig("pie")
    r = render_subject(3, rig, "frontal", ["f08"], resolution=RES)[0]
    idx = model.mesh.landmark_vertices
    lm = np.where(r.geometry.visible[idx, None], r.geometry.screen[idx, :2], np.nan)
    f = fit_image(r.image, lm, back)
    assert f.converged and rotation_error(f.rotation, rig.rotation("frontal")) < 2.0
    normals = r.geometry.normals_cam[f.visible]
    assert lighting_error(f.ell, r.ell, normals=normals)[0] < 0.1


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: d.pop("texEV"), "not a BFM 2009 file: lacks \\['texEV'\\]"),
        (lambda d: d.update(shapePC=d["shapePC"][:-3]), "shapePC: expected"),
        (lambda d: d.update(tl=d["tl"] + 10**6), "tl: expected .t, 3. triangles"),
        (lambda d: d.update(shapeEV=-d["shapeEV"]), "shapeEV: expected variances or SDs >= 0"),
    ],
)
def test_bad_files_are_one_line_naming_file_and_key(linear_model, tmp_path, mutate, message):
    from scipy.io import loadmat

    path = write_2009(tmp_path / "m.mat", linear_model)
    d = {k: v for k, v in loadmat(path).items() if not k.startswith("__")}
    mutate(d)
    savemat(path, d)
    with pytest.raises(ValueError, match=message) as exc:
        read_bfm(path)
    assert "m.mat" in str(exc.value)


def test_other_bad_inputs(linear_model, tmp_path):
    with pytest.raises(ValueError, match="not found"):
        read_bfm(tmp_path / "none.mat")
    (tmp_path / "x.obj").write_text("v 0 0 0\n")
    with pytest.raises(ValueError, match="suffix"):
        read_bfm(tmp_path / "x.obj")
    (tmp_path / "bad.h5").write_bytes(b"not hdf5")
    pytest.importorskip("h5py")
    with pytest.raises(ValueError, match=r"bad\.h5: not a readable HDF5 file"):
        read_bfm(tmp_path / "bad.h5")
    path = write_2009(tmp_path / "m.mat", linear_model)
    with pytest.raises(ValueError, match="landmarks: expected 68 vertex indices"):
        build_bfm_model(path, 4, landmarks=[1, 2, 3])


def test_model_command_builds_from_a_bfm_file(linear_model, tmp_path, capsys):
    from shbmm.cli import main

    path = write_2009(tmp_path / "m.mat", linear_model)
    lm = tmp_path / "lm.txt"
    lm.write_text(" ".join(map(str, ibug_vertices(face_mesh(RES)))))
    out = tmp_path / "bfm.npz"
    assert (
        main(
            [
                "model",
                "--bfm",
                str(path),
                "--exemplars",
                "8",
                "--bfm-landmarks",
                str(lm),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    m = load_model(out)
    assert m.shape_basis.shape[1] == 7 and m.mesh.landmark_names[-1] == "ib68"
    lm.write_text("1 2 x")
    assert (
        main(
            [
                "model",
                "--bfm",
                str(path),
                "--bfm-landmarks",
                str(lm),
                "--out",
                str(tmp_path / "b2.npz"),
            ]
        )
        == 2
    )
    assert "lm.txt: expected 68 vertex indices" in capsys.readouterr().err


@pytest.mark.slow
def test_an_experiment_builds_its_model_from_a_bfm_file_and_runs_a_disk_set(linear_model, tmp_path):

    import _disksets as D

    from shbmm.experiment.config import load_experiment
    from shbmm.studies.runs import run_experiment

    write_2009(tmp_path / "bfm.mat", linear_model)
    (tmp_path / "lm.txt").write_text(" ".join(map(str, ibug_vertices(face_mesh(RES)))))
    D.pie_folder(tmp_path / "pie", subjects=(0, 1), corrupt="04001_27_14.png")
    (tmp_path / "p.toml").write_text(
        'name = "p"\ndataset = "pie-folder"\n[data]\npath = "pie"\n'
        'landmarks = "pts"\n[gallery]\nillumination = "f08"\n'
    )
    exp_text = (
        'name = "b"\nprotocol = "p.toml"\nrecognizers = ["delit-nn/correlation"]\n'
        '[model]\nbfm = "bfm.mat"\nbfm_landmarks = "lm.txt"\nexemplars = 12\n'
        '[report]\nbootstrap = 50\npaper = "none"\n[run]\nworkers = 1\n'
    )
    (tmp_path / "e.toml").write_text(exp_text)
    exp = load_experiment(tmp_path / "e.toml")
    assert exp.model["bfm"] == str(tmp_path / "bfm.mat") and exp.model["n_exemplars"] == 12
    res = run_experiment(exp, tmp_path / "out", cache=tmp_path / "cache")
    models = sorted((tmp_path / "cache" / "models").glob("bfm-*.npz"))
    assert len(models) == 1 and load_model(models[0]).hash == res["provenance"]["model_sha256"]
    assert not [s for s in res["skipped"] if "stage" not in s]  # every fit converged
    assert [s["image"] for s in res["skipped"]] == ["04001_27_14.png"]
    cells = res["recognizers"]["delit-nn/correlation"]["cells"]
    assert all(c["accuracy"] == 1.0 for c in cells)  # 2 subjects, de-lit vertices of one model
    (tmp_path / "e2.toml").write_text(exp_text.replace('"p.toml"', '"s.toml"'))
    (tmp_path / "s.toml").write_text(
        'name = "s"\ndataset = "synthetic-pie"\n[subjects]\ncount = 2'
        '\n[gallery]\nillumination = "f08"\n'
    )
    with pytest.raises(ValueError, match=r"e2\.toml: model\.bfm: a BFM-built model fits images"):
        load_experiment(tmp_path / "e2.toml")
    (tmp_path / "e3.toml").write_text(exp_text.replace("bfm.mat", "none.mat"))
    with pytest.raises(ValueError, match=r"e3\.toml: model\.bfm: no file"):
        load_experiment(tmp_path / "e3.toml")
