import numpy as np
import pandas as pd
import pytest

from shbmm._util.io import read_png
from shbmm._util.rng import image_seed
from shbmm.cli import main
from shbmm.data.synthetic import landmark_columns, render_subject, synthetic_table, write_synthetic
from shbmm.scene.rigs import get_rig


def test_table_covers_the_rig():
    t = synthetic_table("pie", 2)
    assert len(t) == 2 * 3 * 22
    assert set(t["kind"]) == {"single", "ambient"}
    assert t["image_id"].is_unique
    y = synthetic_table("yaleb", [5], illuminations=["A+000E+00", "A+110E+15"])
    assert list(y["subset"]) == [1, 5] and list(y["subject"]) == ["s005", "s005"]


def test_synth_writes_pngs_and_a_manifest_that_match_the_renderer(tmp_path):
    ills = ["f01", "f08", "f03"]
    man = write_synthetic(tmp_path, "pie", [1], poses=["frontal", "profile"], illuminations=ills)
    disk = pd.read_csv(tmp_path / "manifest.csv")
    assert len(disk) == 6 and list(disk.columns[:6]) == [
        "path",
        "image_id",
        "subject",
        "pose",
        "illumination",
        "kind",
    ]
    rig = get_rig("pie")
    r = render_subject(1, rig, "profile", ills)
    row = disk[disk["image_id"] == "pie_s001_profile_f03"].iloc[0]
    assert np.array_equal(read_png(tmp_path / row["path"]), r[2].image)
    names = r[2].geometry.face.mesh.landmark_names
    cols = landmark_columns(names)
    got = row[cols].to_numpy(dtype=float).reshape(-1, 2)
    assert np.allclose(got, r[2].landmarks, atol=1e-3, equal_nan=True)
    assert np.isnan(got[names.index("zy_r")]).all()  # hidden in profile: empty cells
    assert len(man) == 6


def test_synth_is_deterministic(tmp_path):
    a = write_synthetic(tmp_path / "a", "yaleb", [2], illuminations=["A+050E+00"])
    b = write_synthetic(tmp_path / "b", "yaleb", [2], illuminations=["A+050E+00"])
    pa, pb = (tmp_path / d / a["path"][0] for d in "ab")
    assert pa.read_bytes() == pb.read_bytes()
    assert a.equals(b)


def test_cli_synth_and_bad_input(tmp_path, capsys):
    assert (
        main(
            [
                "synth",
                "--rig",
                "yaleb",
                "--subjects",
                "1",
                "--illuminations",
                "A+000E+00",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert (tmp_path / "s000" / "yaleb_s000_frontal_A+000E+00.png").is_file()
    assert (
        main(
            [
                "synth",
                "--rig",
                "pie",
                "--subjects",
                "1",
                "--poses",
                "upside",
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poses" in err[0] and "upside" in err[0]
    with pytest.raises(SystemExit) as exit_:  # argparse's own exit 2, naming the option
        main(["synth", "--subjects", "0", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert "argument --subjects: expected an integer >= 1, got 0" in capsys.readouterr().err


def test_read_png_names_the_bad_file(tmp_path):
    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"x\.png: not a readable image"):
        read_png(tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"missing\.png"):
        read_png(tmp_path / "missing.png")


def test_detected_landmarks_add_named_noise_of_the_given_sd():
    from shbmm.data.synthetic import detected_landmarks
    from shbmm.scene.render import RenderOptions

    exact = np.random.default_rng(0).uniform(0, 128, (2000, 2))
    exact[5] = np.nan  # hidden
    assert detected_landmarks(exact, None, "pie", 3, "side") is exact
    assert detected_landmarks(exact, RenderOptions(), "pie", 3, "side") is exact
    o = RenderOptions(landmark_noise=2.5)
    a = detected_landmarks(exact, o, "pie", 3, "side")
    assert np.isnan(a[5]).all() and np.isfinite(np.delete(a, 5, axis=0)).all()
    err = np.delete(a - exact, 5, axis=0)
    assert err.std() == pytest.approx(2.5, rel=0.05) and abs(err.mean()) < 0.15
    assert np.array_equal(a, detected_landmarks(exact, o, "pie", 3, "side"), equal_nan=True)
    assert not np.array_equal(a, detected_landmarks(exact, o, "pie", 3, "frontal"))
    assert not np.array_equal(a, detected_landmarks(exact, o, "pie", 4, "side"))


@pytest.mark.parametrize("cast", [True, False])
def test_render_subject_equals_one_render_per_illumination(cast):
    """One cast-shadow call for all the lights of a view gives each image and shadow mask of
    its own render (ambient-only f01 has no light: an empty slice)."""
    from shbmm.scene.faces import SUBJECT, make_face
    from shbmm.scene.render import RenderOptions, prepare, render_rig, rig_camera

    rig, ills = get_rig("pie"), ["f01", "f08", "f03", "f17"]
    opts = RenderOptions(cast_shadows=cast)
    face = make_face(4, namespace=SUBJECT, resolution=60)
    geom = prepare(face, rig_camera(rig, "side"))
    got = render_subject(4, rig, "side", ills, options=opts, resolution=60)
    for ill, r in zip(ills, got, strict=True):
        one = render_rig(
            face, rig, "side", ill, options=opts, geometry=geom, seed=image_seed(4, "side", ill, 0)
        )
        assert np.array_equal(r.image, one.image) and np.array_equal(r.shadow, one.shadow)
    assert got[3].shadow.any() == cast  # f17, a side flash on a side view: some cast shadow


def test_a_repeated_illumination_or_pose_is_refused_before_any_render(tmp_path, capsys):
    """``shbmm synth --illuminations f01,f01`` wrote two manifest rows for one image."""
    from shbmm.cli import main

    with pytest.raises(ValueError, match=r"illuminations\[1\]: 'f01' is listed twice"):
        synthetic_table("pie", [0], illuminations=["f01", "f01"])
    with pytest.raises(ValueError, match=r"poses\[1\]: 'side' is listed twice"):
        synthetic_table("pie", [0], poses=["side", "side"])
    argv = ["synth", "--rig", "pie", "--subjects", "1", "--illuminations", "f01,f05,f01"]
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    assert "'f01' is listed twice" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    for layout, ills in (("pie", "f08,f08"), ("croppedyale", "A+000E+00,A+000E+00")):
        argv = ["synth", "--layout", layout, "--subjects", "1", "--illuminations", ills]
        assert main([*argv, "--out", str(tmp_path / layout)]) == 2  # an archive's files too
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "illumination[1]: " in err and "is listed twice" in err
        assert not (tmp_path / layout).exists()


def test_an_archive_is_written_with_the_real_names_sizes_and_true_landmarks(tmp_path):
    """write_archive: CroppedYale's names and 192 x 168 PGMs, the ambient image, and the true
    landmarks in the cropped frame (the side columns cut: u moves by 12 px); PIE's names."""
    from shbmm._util.io import read_png
    from shbmm.data.folders import pie_files, yale_files
    from shbmm.data.synthetic import write_archive

    rows = write_archive(
        tmp_path / "Y", "croppedyale", [1], illuminations=["ambient", "A+000E+00"], resolution=41
    )
    assert rows["file"].tolist() == [
        "yaleB02/yaleB02_P00_Ambient.pgm",
        "yaleB02/yaleB02_P00A+000E+00.pgm",
    ]
    img = read_png(tmp_path / "Y" / rows["file"][1])
    assert img.shape == (192, 168) and img.max() > 50
    listing, rejected = yale_files(tmp_path / "Y")
    assert rejected == [] and set(listing["illumination"]) == {"ambient", "A+000E+00"}
    lm = rows["landmarks"][1]
    seen = lm[np.isfinite(lm).all(1)]
    assert ((seen >= 0) & (seen < [168, 192])).all()  # inside the cropped frame
    nose = seen[:, 0].mean()
    assert abs(nose - 84) < 8  # the face in the middle of the 168 columns
    pie = write_archive(tmp_path / "P", "pie", [0], illuminations=["f08"], resolution=41)
    assert pie["file"].tolist() == ["04000_27_08.jpg", "04000_05_08.jpg", "04000_22_08.jpg"]
    table, rejected = pie_files(tmp_path / "P", poses={"27": "frontal"})
    assert rejected == [] and sorted(table["pose"]) == ["c05", "c22", "frontal"]
