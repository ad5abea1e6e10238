"""The [data] table of protocols on disk: checked against the files' names, errors one line."""

from pathlib import Path

import _disksets as D
import pytest

from shbmm.experiment.protocol import load_protocol, protocol_rig

HEAD = 'name = "p"\ndataset = "{kind}"\n'
GALLERY = '[gallery]\nillumination = "A+000E+00"\n'


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("src")
    D.cropped_yale(tmp / "Y", subjects=(0, 1, 2))
    return tmp


def _load(root, text):
    (root / "p.toml").write_text(text)
    return load_protocol(root / "p.toml")


def test_a_yale_folder_protocol_resolves_subjects_poses_and_subsets(root):
    p = _load(
        root,
        HEAD.format(kind="yaleb-folder") + '[data]\npath = "Y"\nlandmarks = "pts"\n'
        '[subjects]\nlist = ["yaleB03", "yaleB01"]\n[images]\n'
        "illuminations = { subsets = [1] }\n" + GALLERY,
    )
    assert p.subjects == (2, 0) and p.images_poses == ("P00",) and p.data.kind == "yaleb-folder"
    assert len(p.images_illuminations) == 7 and protocol_rig(p).name == "yaleb-folder"
    p = _load(
        root, HEAD.format(kind="yaleb-folder") + '[data]\npath = "Y"\nlandmarks = "pts"\n' + GALLERY
    )
    assert p.subjects == (0, 1, 2)  # all by default


@pytest.mark.parametrize(
    ("body", "key", "message"),
    [
        ("", "data", "dataset .yaleb-folder. needs a \\[data\\] table"),
        ('[data]\nlandmarks = "pts"\n', "data.path", "missing required key"),
        ('[data]\npath = "nowhere"\nlandmarks = "pts"\n', "data.path", "no folder"),
        ('[data]\npath = "Y"\n', "data.landmarks", "a folder needs landmarks"),
        (
            '[data]\npath = "Y"\nlandmarks = "lm.csv"\n',
            "data.landmarks",
            "expected 'pts', 'detect' or a CSV file, no file 'lm.csv'",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "detect"\ndetector = "cnn"\n',
            "data.detector",
            "unknown value 'cnn'",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "detect"\nupsample = 5\n',
            "data.upsample",
            "expected an integer",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "pts"\nupsample = 1\n',
            "data.upsample",
            "only with landmarks = 'detect'",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "pts"\npooling = "all"\n',
            "data.pooling",
            "unknown value 'all'",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "pts"\ngamma = -1\n',
            "data.gamma",
            "expected a number > 0",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "pts"\npattern = "x"\n',
            "data.pattern",
            "only for dataset",
        ),
        ('[data]\npath = "Y"\nlandmarks = "pts"\ncolour = 1\n', "data.colour", "unknown key"),
        (
            '[data]\npath = "Y"\nlandmarks = "pts"\n[subjects]\ncount = 9\n',
            "subjects.count",
            "expected an integer from 2 to 3, got 9",
        ),
        (
            '[data]\npath = "Y"\nlandmarks = "pts"\n[subjects]\nlist = ["yaleB01", "x"]\n',
            "subjects.list\\[1\\]",
            "unknown subject 'x'",
        ),
    ],
)
def test_data_errors_name_file_and_key(root, body, key, message):
    with pytest.raises(ValueError, match=f"p.toml: {key}: {message}"):
        _load(root, HEAD.format(kind="yaleb-folder") + body + GALLERY)


def test_synthetic_sets_take_no_data_table_and_need_subjects(root):
    with pytest.raises(ValueError, match=r"p\.toml: data: only for data sets on disk"):
        _load(
            root,
            HEAD.format(kind="synthetic-yaleb") + "[subjects]\ncount = 2\n[data]\n"
            'path = "Y"\n' + GALLERY,
        )
    with pytest.raises(ValueError, match=r"p\.toml: subjects: missing required key"):
        _load(root, HEAD.format(kind="synthetic-yaleb") + GALLERY)
    with pytest.raises(ValueError, match=r"data\.path: no manifest file"):
        _load(root, HEAD.format(kind="manifest") + '[data]\npath = "m.csv"\n' + GALLERY)


def test_the_shipped_croppedyale_protocol_loads_on_a_folder_laid_out_as_the_data(tmp_path):
    shipped = Path(__file__).resolve().parents[2] / "protocols" / "croppedyale_subsets.toml"
    (tmp_path / "protocols").mkdir()
    (tmp_path / "protocols" / shipped.name).write_text(shipped.read_text())
    D.cropped_yale(tmp_path / "data" / "CroppedYale", subjects=(0, 1))
    p = load_protocol(tmp_path / "protocols" / shipped.name)
    assert p.subjects == (0, 1) and p.images_poses == ("P00",)
    assert len(p.images_illuminations) == 64 and p.cells_cols == ("subset",)


def test_files_no_selection_uses_are_not_reported_skipped(root):
    """Issue 27: without landmarks anywhere ("pts", none written), only the files the
    protocol would have fitted are listed as skipped; the Ambient images, the other subsets'
    lights and yaleB02 (not a test subject) are not the run's business."""
    from shbmm.experiment.sources import disk_rows

    p = _load(
        root,
        HEAD.format(kind="yaleb-folder") + '[data]\npath = "Y"\nlandmarks = "pts"\n'
        '[subjects]\nlist = ["yaleB03", "yaleB01"]\n[images]\n'
        "illuminations = { subsets = [1] }\n" + GALLERY,
    )
    listing, _ = p.data.listing()
    subset1 = set(p.images_illuminations)
    chosen = listing["subject"].isin(["yaleB01", "yaleB03"]) & listing["illumination"].isin(subset1)
    want = set(listing.loc[chosen, "file"])
    assert want and not any("Ambient" in f or "yaleB02" in f for f in want)
    skipped = disk_rows(p).attrs["skipped"]
    assert {d["image"] for d in skipped} == want  # before: every file of the folder
    assert all(d["reason"].startswith("landmarks: no landmark file") for d in skipped)


def test_an_unreadable_file_the_protocol_uses_is_still_skipped(root):
    """The corrupt yaleB02_P00A-050E+00.pgm (subset 3) is listed when subset 3 is selected."""
    from shbmm.experiment.sources import disk_rows

    text = (
        HEAD.format(kind="yaleb-folder") + '[data]\npath = "Y"\nlandmarks = "Y/landmarks.csv"\n'
        "[images]\nilluminations = { subsets = [%s] }\n" + GALLERY
    )
    used = disk_rows(_load(root, text % "1, 3")).attrs["skipped"]
    assert [d["image"] for d in used] == ["yaleB02/yaleB02_P00A-050E+00.pgm"]
    assert used[0]["reason"].startswith("read: ")
    assert disk_rows(_load(root, text % "1")).attrs["skipped"] == []


def test_detected_landmarks_are_pooled_per_pose_by_default_on_a_folder(root):
    pytest.importorskip("dlib")
    p = _load(
        root,
        HEAD.format(kind="yaleb-folder") + '[data]\npath = "Y"\nlandmarks = "detect"\n' + GALLERY,
    )
    assert p.data.landmarks == "detect" and p.data.pooling == "subject-pose"
    assert (p.data.detector.method, p.data.detector.upsample) == ("hog", 1)
    p = _load(
        root, HEAD.format(kind="yaleb-folder") + '[data]\npath = "Y"\nlandmarks = "pts"\n' + GALLERY
    )
    assert p.data.pooling == "image" and p.data.detector is None  # landmarks given: as given


def test_data_gives_the_folder_in_place_of_the_protocols_path(root, tmp_path):
    """`shbmm run --data`: the archive where the user keeps it; the shipped path need not exist."""
    text = HEAD.format(kind="yaleb-folder") + '[data]\npath = "nowhere"\nlandmarks = "pts"\n'
    (tmp_path / "p.toml").write_text(text + GALLERY)
    with pytest.raises(ValueError, match=r"data\.path: no folder"):
        load_protocol(tmp_path / "p.toml")
    p = load_protocol(tmp_path / "p.toml", data=root / "Y")
    assert p.data.path == (root / "Y").resolve() and p.subjects == (0, 1, 2)
    synth = 'name = "s"\ndataset = "synthetic-pie"\n[subjects]\ncount = 2\n'
    synth += '[gallery]\nillumination = "f08"\n'
    (tmp_path / "s.toml").write_text(synth)
    with pytest.raises(ValueError, match=r"s\.toml: dataset: --data is for data sets on disk"):
        load_protocol(tmp_path / "s.toml", data=root / "Y")
