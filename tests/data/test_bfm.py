"""Basel Face Model import: fixture files in the real 2009 .mat and 2017 statismo .h5 layouts
(as eos, Deep3DFaceRecon, statismo and scalismo read them; :mod:`shbmm.data.bfm`), written here
from synthetic exemplar faces with a planted spread; the SHBMM built from faces sampled from
them has that spread in mm and fits an image; eos landmark mapping files are read."""

import numpy as np
import pytest
from scipy.io import savemat

from shbmm.data.bfm import bfm_exemplar_vectors, build_bfm_model, read_bfm, sample_faces
from shbmm.data.ibug import IBUG68_NAMES, ibug_vertices
from shbmm.data.synthetic import render_subject
from shbmm.fitting.fit import fit_image, lighting_error
from shbmm.fitting.pose import rotation_error
from shbmm.geometry.mesh import face_mesh, vertex_normals
from shbmm.model import load_model, pca
from shbmm.scene.faces import EXEMPLAR, make_face
from shbmm.scene.rigs import get_rig

RES = 41
F32 = np.float32


@pytest.fixture(scope="module")
def linear_model():
    """The planted model, in mm and on 0-1: shape and grey-albedo PCA (orthonormal bases, SDs)
    of 16 synthetic exemplars, and the RGB colour PCA of that grey albedo."""
    faces = [make_face(s, namespace=EXEMPLAR, resolution=RES) for s in range(16)]
    s_mean, s_basis, s_sd = pca(np.stack([f.vertices.ravel() for f in faces]))
    a_mean, a_basis, a_sd = pca(np.stack([f.albedo for f in faces]))
    # RGB colour with equal channels: an orthonormal basis of the repeated albedo basis
    c_mean = np.repeat(a_mean, 3)
    c_basis = np.repeat(a_basis, 3, axis=0) / np.sqrt(3)
    return {
        "s": (s_mean, s_basis, s_sd),
        "a": (a_mean, a_basis, a_sd),
        "c": (c_mean, c_basis, a_sd * np.sqrt(3)),
        "tris": face_mesh(RES).triangles.astype(np.int64),
    }


def write_2009(path, lin, *, flip=False):
    """``01_MorphableModel.mat`` as the real file has it: float32, µm, orthonormal ``shapePC`` /
    ``texPC`` (unscaled), ``shapeEV`` / ``texEV`` standard deviations (k, 1) in µm and on
    0-255, colour on 0-255, ``tl`` (t, 3) integers counted from 1."""
    (sm, sb, ss), (cm, cb, cs) = lin["s"], lin["c"]
    tl = lin["tris"][:, ::-1] if flip else lin["tris"]
    savemat(
        path,
        {
            "shapeMU": (sm * 1e3).astype(F32)[:, None],
            "shapePC": sb.astype(F32),
            "shapeEV": (ss * 1e3).astype(F32)[:, None],
            "texMU": (cm * 255).astype(F32)[:, None],
            "texPC": cb.astype(F32),
            "texEV": (cs * 255).astype(F32)[:, None],
            "tl": (tl + 1).astype(np.int32),
        },
    )
    return path


def write_2017(path, lin, *, version=(0, 9)):
    """``model2017-1_*.h5`` as statismo / scalismo write it: per model group (``shape``,
    ``color``) ``model/{mean (3n,), pcaBasis (3n, k), pcaVariance (k,), noiseVariance}`` and
    ``representer/{points (3, n), cells (3, t)}``; ``/version/{majorVersion, minorVersion}``.
    Version 0.9 stores the orthonormal basis, 0.8 the basis times the SDs; None writes no
    version. mm, colour on 0-1."""
    h5py = pytest.importorskip("h5py")
    (sm, sb, ss), (cm, cb, cs) = lin["s"], lin["c"]
    with h5py.File(path, "w") as f:
        for group, (m, b, s) in (("shape", (sm, sb, ss)), ("color", (cm, cb, cs))):
            g = f.create_group(group)
            g["model/mean"] = m.astype(F32)
            g["model/pcaBasis"] = (b * s if version == (0, 8) else b).astype(F32)
            g["model/pcaVariance"] = (s**2).astype(F32)
            g["model/noiseVariance"] = np.zeros(1, F32)
            rep = g.create_group("representer")
            rep.attrs["name"] = "itkStandardMeshRepresenter"
            rep.attrs["datasetType"] = "POLYGON_MESH"
            rep["points"] = m.reshape(-1, 3).T.astype(F32)
            rep["cells"] = lin["tris"].T.astype(np.int32)
        if version is not None:
            f["version/majorVersion"] = np.int32(version[0])
            f["version/minorVersion"] = np.int32(version[1])
    return path


LAYOUTS = {
    "2009": lambda p, lin: write_2009(p / "01_MorphableModel.mat", lin),
    "2017": lambda p, lin: write_2017(p / "model2017-1_bfm_nomouth.h5", lin),
    "2017-v0.8": lambda p, lin: write_2017(p / "v08.h5", lin, version=(0, 8)),
    "2017-unversioned": lambda p, lin: write_2017(p / "nov.h5", lin, version=None),
}


def test_2009_and_2017_layouts_read_the_same_model(linear_model, tmp_path):
    (s_mean, s_basis, s_sd), (c_mean, c_basis, c_sd) = linear_model["s"], linear_model["c"]
    models = {k: read_bfm(w(tmp_path, linear_model)) for k, w in LAYOUTS.items()}
    a = models["2009"]
    assert a.version == "2009" and models["2017"].version == "2017"
    # µm -> mm and 0-255 -> 0-1 on the mean and the SDs; the orthonormal bases as stored
    for got, want in (
        (a.shape_mean.ravel(), s_mean),
        (a.shape_sd, s_sd),
        (a.shape_basis, s_basis),
        (a.color_mean.ravel(), c_mean),
        (a.color_sd, c_sd),
        (a.color_basis, c_basis),
    ):
        assert np.allclose(got, want, rtol=1e-4, atol=1e-5)
    for name, b in models.items():
        for k in ("shape_mean", "shape_basis", "shape_sd", "color_mean", "color_basis", "color_sd"):
            assert np.allclose(getattr(a, k), getattr(b, k), rtol=1e-4, atol=1e-4), (name, k)
        assert np.array_equal(a.triangles, b.triangles), name
    assert np.array_equal(a.triangles, face_mesh(RES).triangles)  # tl counted from 1
    flipped = read_bfm(write_2009(tmp_path / "flip.mat", linear_model, flip=True))
    assert np.array_equal(flipped.triangles, a.triangles)  # wound inward: turned back


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_sampled_faces_have_the_planted_spread_in_mm_and_colour_on_0_1(
    linear_model, tmp_path, layout
):
    """Projected on the planted orthonormal basis, 2000 sampled faces spread by the planted
    SDs (mm; the file's µm / 1e3 for 2009), and the mean face is a face's width in mm."""
    (s_mean, s_basis, s_sd), (a_mean, a_basis, a_sd) = linear_model["s"], linear_model["a"]
    bfm = read_bfm(LAYOUTS[layout](tmp_path, linear_model))
    n = 2000
    shapes, albedo = sample_faces(bfm, n, seed=3)
    width = np.ptp(shapes.mean(0)[:, 0])
    assert 100 < width < 250  # mm: not µm (~1e5) nor m (~0.15)
    assert width == pytest.approx(np.ptp(s_mean.reshape(-1, 3)[:, 0]), rel=0.02)
    coef = (shapes.reshape(n, -1) - s_mean) @ s_basis
    assert coef.std(0, ddof=1) == pytest.approx(s_sd, rel=0.08)  # 5 sampling SDs (1/sqrt(2n))
    # grey colour: luminance is the albedo, its spread the planted albedo SDs (on 0-1)
    assert np.mean((albedo <= 0) | (albedo >= 1)) < 1e-3  # hardly clipped
    a_coef = (albedo - a_mean) @ a_basis
    assert a_coef.std(0, ddof=1) == pytest.approx(a_sd, rel=0.08)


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
        # a basis scaled by the unit (as this repository's fixtures once had it): refused
        (lambda d: d.update(shapePC=d["shapePC"] * 1e3), "shapePC: expected orthonormal col"),
        (
            lambda d: d.update(texPC=d["texPC"][:, [0, *range(len(d["texEV"]) - 1)]]),
            "texPC: .* columns 0 and 1 are not",
        ),
        # a file already in mm (or colour already on 0-1): 1000x (255x) off, refused
        (
            lambda d: d.update(shapeMU=d["shapeMU"] / 1e3, shapeEV=d["shapeEV"] / 1e3),
            "shapeMU: mean face 0.139\\d* mm wide after µm -> mm",
        ),
        (lambda d: d.update(texMU=d["texMU"] / 255), "texMU: colour mean spans .* 0-255 -> 0-1"),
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


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda f: f["version/minorVersion"].write_direct(np.array(7, np.int32)), "0.7"),
        (
            lambda f: f["color/model/mean"].write_direct(f["color/model/mean"][:] * 255),
            "color/model/mean: colour mean spans .* 0-1 -> 0-1",
        ),
        (
            lambda f: f["shape/model/pcaBasis"].write_direct(f["shape/model/pcaBasis"][:] * 2),
            "shape/model/pcaBasis: expected orthonormal columns",
        ),
    ],
)
def test_bad_2017_files_are_one_line(linear_model, tmp_path, mutate, message):
    h5py = pytest.importorskip("h5py")
    path = write_2017(tmp_path / "m.h5", linear_model)
    with h5py.File(path, "r+") as f:
        mutate(f)
    with pytest.raises(ValueError, match=message) as exc:
        read_bfm(path)
    assert "m.h5" in str(exc.value) and "\n" not in str(exc.value)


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


#: iBUG points and comments of eos's ``share/ibug_to_bfm2009.txt`` (its layout: the contour
#: 1-17 and inner-mouth points unmapped); the vertices are filled in for the fixture's mesh.
EOS_2009_POINTS = {
    18: "right eyebrow outer-corner (4.6)",
    20: "right eyebrow middle, vertical middle (4.4, the MPEG point is on top of the brow though)",
    22: "right eyebrow inner-corner (4.2)",
    23: "left eyebrow inner-corner (4.1)",
    25: "left eyebrow middle (4.3, the MPEG point is on top of the brow though)",
    27: "left eyebrow outer-corner (4.5)",
    31: "nose-tip (9.3)",
    34: "nose-lip junction (9.15)",
    37: "right eye outer-corner (3.12)",
    40: "right eye inner-corner (3.8)",
    43: "left eye inner-corner (3.11)",
    46: "left eye outer-corner (3.7)",
    49: "right mouth corner (8.4)",
    52: "upper lip middle top (8.1)",
    55: "left mouth corner (8.3)",
    58: "lower lip middle bottom (8.2)",
    63: "upper lip middle bottom (2.2)",
    67: "lower lip middle top (2.3)",
}


def write_eos_mapping(path, vertices, points=EOS_2009_POINTS, *, extra=""):
    """An eos landmark mapping in the real file's layout: header comments, a
    ``[landmark_mappings]`` table of ``N = vertex  # comment`` (N iBUG 1..68, vertex from 0),
    commented-out points, and the ``[contour_landmarks]`` table of multi-line arrays."""
    lines = [
        "# Mapping from the 68-point ibug annotations to the BFM (2009) (3DMM vertex indices).",
        "# The numbers in brackets are MPEG-4 facial feature point numbers.",
        "",
        "[landmark_mappings] # A mapping from input landmarks (ibug, lhs) to output landmarks "
        "(BFM, rhs)",
        "            # 1 to 8 are the right contour landmarks",
        "            # chin bottom (2.1, MPEG point not marked in the BFM)",
        "            # 10 to 17 are the left contour landmarks",
    ]
    for n in range(1, 69):
        if n in points:
            lines.append(f"{n:>2} = {int(vertices[n - 1]):>5}  # {points[n]}")
        elif n in (61, 62, 64, 65, 66, 68):
            lines.append(f"#{n}         # inner lip point not marked")
    lines += [extra, "", "", "# Definitions of which 2D landmarks make up the right and left face"]
    lines += ["[contour_landmarks]", "right = [  1,"]
    lines += [f"{'':11}{i}," for i in range(2, 8)] + [f"{'':11}8", "        ]"]
    lines += ["left  = [ 10,"] + [f"{'':10}{i}," for i in range(11, 17)]
    lines += [f"{'':10}17", "        ]", ""]
    path.write_text("\n".join(lines))
    return path


def test_eos_landmark_mapping_files_are_read(linear_model, tmp_path):
    """eos's partial mapping gives a model with those points only, in iBUG order, vertices as
    written (from 0); a complete one is the same model as 68 plain integers."""
    path = write_2009(tmp_path / "m.mat", linear_model)
    idx = ibug_vertices(face_mesh(RES))
    eos = write_eos_mapping(tmp_path / "ibug_to_bfm2009.txt", idx)
    model = build_bfm_model(path, 4, landmarks=eos)
    names = [f"ib{n:02d}" for n in sorted(EOS_2009_POINTS)]
    assert model.mesh.landmark_names == names and len(names) == 18
    assert model.mesh.landmark_vertices.tolist() == [int(idx[n - 1]) for n in EOS_2009_POINTS]
    vertices = model.mesh.landmark_vertices.tolist()
    assert model.provenance["landmarks"] == dict(zip(names, vertices, strict=True))
    every = {n: "" for n in range(1, 69)}
    full = build_bfm_model(path, 4, landmarks=write_eos_mapping(tmp_path / "all.txt", idx, every))
    (tmp_path / "plain.txt").write_text(" ".join(map(str, idx)))
    plain = build_bfm_model(path, 4, landmarks=tmp_path / "plain.txt")
    assert full.mesh.landmarks == plain.mesh.landmarks and list(full.mesh.landmarks) == list(
        IBUG68_NAMES
    )


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("69 = 5  # not an iBUG point", "landmark_mappings.69: expected an iBUG point number"),
        ('30 = "nose_tip"', "landmark_mappings.30: expected a vertex index .counted from 0"),
        ("30 = 99999", "landmarks: vertex indices outside 0..1885: {'ib30': 99999}"),
        ("31 = 4", "not a readable eos landmark mapping .TOML"),  # 31 twice
    ],
)
def test_bad_eos_mapping_files_are_one_line(linear_model, tmp_path, extra, message):
    path = write_2009(tmp_path / "m.mat", linear_model)
    eos = write_eos_mapping(tmp_path / "map.txt", ibug_vertices(face_mesh(RES)), extra=extra)
    with pytest.raises(ValueError, match=message) as exc:
        build_bfm_model(path, 4, landmarks=eos)
    assert "\n" not in str(exc.value)
    few = write_eos_mapping(tmp_path / "few.txt", range(68), {31: "nose-tip (9.3)"})
    with pytest.raises(ValueError, match="landmarks: 1 landmarks: a pose needs at least 4"):
        build_bfm_model(path, 4, landmarks=few)


@pytest.mark.slow
def test_a_model_with_eos_partial_landmarks_fits_an_image_by_name(linear_model, tmp_path):
    """The 18 inner points of a 2009-style mapping (no contour) recover pose and lighting."""
    path = write_2009(tmp_path / "m.mat", linear_model)
    eos = write_eos_mapping(tmp_path / "ibug_to_bfm2009.txt", ibug_vertices(face_mesh(RES)))
    model = build_bfm_model(path, 16, landmarks=eos, seed=0)
    rig = get_rig("pie")
    r = render_subject(3, rig, "frontal", ["f08"], resolution=RES)[0]
    idx = model.mesh.landmark_vertices
    lm = np.where(r.geometry.visible[idx, None], r.geometry.screen[idx, :2], np.nan)
    f = fit_image(r.image, lm, model)
    assert f.converged and rotation_error(f.rotation, rig.rotation("frontal")) < 2.0
    normals = r.geometry.normals_cam[f.visible]
    assert lighting_error(f.ell, r.ell, normals=normals)[0] < 0.1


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


def test_a_cached_bfm_model_is_the_one_its_name_says(linear_model, tmp_path, caplog):
    """Issue 26 §3: another model copied over a cached file's name was used without a word;
    now its provenance is checked against the request and it is rebuilt, said once."""
    import logging

    from shbmm.data.bfm import cached_bfm_model_path

    f = write_2009(tmp_path / "01_MorphableModel.mat", linear_model)
    path = cached_bfm_model_path(tmp_path / "c", bfm=f, n_exemplars=6, seed=0)
    good = load_model(path).hash
    other = cached_bfm_model_path(tmp_path / "c", bfm=f, n_exemplars=6, seed=1)
    path.write_bytes(other.read_bytes())  # a good model file, of another draw
    with caplog.at_level(logging.WARNING, logger="shbmm.cache"):
        assert cached_bfm_model_path(tmp_path / "c", bfm=f, n_exemplars=6, seed=0) == path
    assert load_model(path).hash == good
    (record,) = caplog.records
    assert "holds another model" in record.getMessage() and "'seed': 1" in record.getMessage()
