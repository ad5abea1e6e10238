"""Reading a data set on disk into table rows: each file once, hashed, problems listed."""

import dataclasses
import hashlib
from pathlib import Path

import _disksets as D
import numpy as np
import pandas as pd
import pytest

from shbmm.data.disk import DataSource, disk_table


@pytest.fixture(scope="module")
def pie(tmp_path_factory):
    return D.pie_folder(tmp_path_factory.mktemp("pie") / "p", subjects=(0, 1))


def test_rows_carry_bytes_hash_size_and_68_points(pie):
    table, skipped = disk_table(DataSource("pie-folder", pie, "pts", poses=(("27", "frontal"),)))
    assert [s["image"] for s in skipped] == ["04002_05_08.png"]  # the corrupt file
    assert len(table) == 2 * 2 * 5 and table["image_id"].is_unique
    r = table.iloc[0]
    assert r["sha256"] == hashlib.sha256(Path(r["path"]).read_bytes()).hexdigest()
    assert (r["height"], r["width"]) == (128, 128) and r["landmark_set"] == "ibug68"
    assert r["landmarks"].shape == (68, 2) and set(table["pose"]) == {"frontal", "c05"}
    assert list(table["seed"].unique()) == [0, 1] and set(table["kind"]) == {"single", "ambient"}


def test_missing_landmarks_and_odd_sizes_are_listed_not_dropped(pie):
    (pie / "04000_27_05.pts").unlink()
    small = pie / "04001_27_05.png"
    import cv2

    cv2.imwrite(str(small), np.zeros((64, 64), np.uint8))
    (pie / "04000_27_14.pts").write_text("version: 1\nn_points: 2\n{\n1 2\n}\n")
    _, skipped = disk_table(DataSource("pie-folder", pie, "pts"))
    why = {s["image"]: s["reason"] for s in skipped}
    assert why["04000_27_05.png"] == "landmarks: no landmark file 04000_27_05.pts"
    assert why["04001_27_05.png"].startswith("read: 64 x 64 pixels, the data set's images are 128")
    assert why["04000_27_14.png"].startswith("landmarks: ") and "n_points" in why["04000_27_14.png"]


def test_landmark_csv_by_subject_and_pose_or_by_file(tmp_path):
    root = D.cropped_yale(tmp_path / "y", subjects=(0, 1), corrupt="yaleB01_P00A+000E+20.pgm")
    lm = pd.read_csv(root / "landmarks.csv")
    table, _ = disk_table(DataSource("yaleb-folder", root, str(root / "landmarks.csv")))
    row = table[table["subject"] == "yaleB02"].iloc[0]
    own = lm[lm["subject"] == "yaleB02"].iloc[0].filter(like="lm_").to_numpy(float)
    assert row["landmark_set"] == "shbmm"
    assert np.allclose(row["landmarks"].ravel(), own, equal_nan=True)
    lm[lm["subject"] == "yaleB01"].drop(columns=["subject", "pose"]).assign(
        path="yaleB01_P00A+000E+00.pgm"
    ).to_csv(tmp_path / "one.csv", index=False)
    table, skipped = disk_table(DataSource("yaleb-folder", root, str(tmp_path / "one.csv")))
    assert list(table["file"]) == ["yaleB01/yaleB01_P00A+000E+00.pgm"]
    assert sum(s["reason"].startswith("landmarks: no row") for s in skipped) == 2 * 12 - 2
    pd.DataFrame({"a": [1]}).to_csv(tmp_path / "none.csv", index=False)
    _, skipped = disk_table(DataSource("yaleb-folder", root, str(tmp_path / "none.csv")))
    assert all("no landmark columns" in s["reason"] for s in skipped if "landmarks" in s["reason"])


def test_rig_of_a_listing():
    src = DataSource("manifest", Path("m.csv"))
    t = pd.DataFrame(
        {
            "subject": ["a", "b"],
            "pose": ["p", "q"],
            "illumination": ["l1", "amb"],
            "kind": ["single", "ambient"],
            "azimuth": [10.0, np.nan],
            "elevation": [0.0, np.nan],
            "subset": [2, 0],
            "file": ["x", "y"],
        }
    )
    rig = src.rig(t)
    assert list(rig.poses) == ["p", "q"] and rig.ambient == "amb"
    assert rig.illuminations["l1"].kind == "single" and rig.illuminations["l1"].subset == 2
    assert src.root == Path(".")


def test_pooled_landmarks_are_the_median_and_outliers_are_counted():
    from shbmm.data.disk import pool_landmarks

    base = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    marks = [base + 0.1, base - 0.1, base, None, base + 30.0, base + 0.2]  # a miss, an outlier
    med, outliers = pool_landmarks(marks)
    np.testing.assert_allclose(med, base + 0.1)  # median of -0.1, 0, 0.1, 0.2, 30 (per point)
    assert outliers == 1  # 30 px off a face of size ~7 px
    hidden = base.copy()
    hidden[0] = np.nan
    med, _ = pool_landmarks([hidden, hidden])
    assert np.isnan(med[0]).all() and np.isfinite(med[1:]).all()  # hidden everywhere: hidden
    assert pool_landmarks([None, None]) == (None, 0)


def test_subject_pose_pooling_gives_every_image_of_a_pose_one_landmark_set(tmp_path):
    """An image without its own .pts takes its pose's median (one batch to fit); a pose where
    no image has landmarks is still skipped, with its reason."""
    pie = D.pie_folder(tmp_path / "p", subjects=(0,))
    from shbmm.data.ibug import read_pts

    shift = {"01": 0.0, "05": 0.4, "08": -0.4, "11": 0.2}  # each image's landmarks a bit off
    for flash, d in shift.items():
        f = pie / f"04000_27_{flash}.pts"
        D.write_pts(f, read_pts(f) + d)
    (pie / "04000_27_14.pts").unlink()
    for f in pie.glob("04000_05_*.pts"):
        f.unlink()  # the side pose: no landmarks at all
    src = DataSource("pie-folder", pie, "pts", poses=(("27", "frontal"), ("05", "side")))
    alone, _ = disk_table(src)
    pooled, skipped = disk_table(dataclasses.replace(src, pooling="subject-pose"))
    assert len(alone) == 4 and len(pooled) == 5  # 04000_27_14 kept, with the pose's median
    front = pooled[pooled["pose"] == "frontal"]
    first = front["landmarks"].iloc[0]
    assert all(np.array_equal(m, first, equal_nan=True) for m in front["landmarks"])
    own = read_pts(pie / "04000_27_01.pts")
    np.testing.assert_allclose(first, own + 0.1, atol=1e-9)  # median of 0, 0.4, -0.4, 0.2
    assert pooled.attrs["landmarks"] == {"outliers": 0, "pooled": 1}
    side = {s["image"]: s["reason"] for s in skipped if "04000_05_" in s["image"]}
    assert len(side) == 5 and all("nor in any image of its pose" in r for r in side.values())


def test_only_the_files_asked_for_are_read(pie):
    """Subjects, poses and illuminations select files before they are read: the others are
    neither read (the corrupt 04002 file is another subject's) nor reported."""
    src = DataSource("pie-folder", pie, "pts", poses=(("27", "frontal"),))
    table, skipped = disk_table(src, subjects=[0], poses=["frontal"], illuminations=["f08"])
    assert table["image_id"].tolist() == ["04000_27_08"] and skipped == []
