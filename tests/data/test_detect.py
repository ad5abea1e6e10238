"""dlib's face and landmark detector: settings, the cache, the error measure, and on renders."""

import dataclasses
import json
from typing import ClassVar

import _disksets as D
import numpy as np
import pytest

from shbmm._util.validation import ConfigError
from shbmm.data.detect import (
    Detection,
    Detector,
    cached_detection,
    detect_files,
    inter_ocular,
    landmark_error,
)
from shbmm.data.disk import DataSource, disk_table


def _eyes_apart(iod: float) -> np.ndarray:
    pts = np.zeros((68, 2))
    pts[36:42] = [0.0, 0.0]
    pts[42:48] = [iod, 0.0]
    return pts


def test_detector_settings_are_checked_before_any_work():
    with pytest.raises(ConfigError, match="upsample"):
        Detector(upsample=4)
    with pytest.raises(ConfigError, match="detector: unknown value 'cnn'"):
        Detector("cnn")
    with pytest.raises(ConfigError, match="points"):
        Detector(points=49)
    assert Detector().key() != Detector(upsample=2).key() != Detector(points=5).key()


def test_landmark_error_is_the_mean_distance_over_the_inter_ocular_distance():
    truth = _eyes_apart(40.0)
    moved = truth + np.array([3.0, 4.0])  # every point 5 px off
    assert landmark_error(moved, truth) == pytest.approx((5.0, 5.0 / 40.0))
    hidden = truth.copy()
    hidden[10] = np.nan  # a point the head hides is left out, not counted as an error
    moved[10] = [1e6, 1e6]
    assert landmark_error(moved, hidden) == pytest.approx((5.0, 0.125))
    hidden[42:48] = np.nan  # one eye hidden: no inter-ocular distance, pixels still
    assert np.isnan(inter_ocular(hidden)) and np.isnan(landmark_error(moved, hidden)[1])


class _Counting(Detector):
    """A stand-in detector: a face in images whose mean is over 10, counted calls."""

    calls: ClassVar[list] = []

    def detect(self, image):
        type(self).calls.append(1)
        if image.mean() <= 10:
            return None
        return Detection((1.0, 2.0, 30.0, 40.0), 0.5, np.arange(136.0).reshape(68, 2), 2)


def test_a_file_is_detected_once_and_a_miss_is_kept_too(tmp_path):
    _Counting.calls = []
    det = _Counting()
    bright, dark = np.full((8, 8), 100.0), np.zeros((8, 8))
    first = cached_detection(bright, "ab" * 32, det, tmp_path)
    again = cached_detection(bright, "ab" * 32, det, tmp_path)
    assert len(_Counting.calls) == 1 and again.box == first.box and again.faces == 2
    np.testing.assert_array_equal(again.points, first.points)
    assert cached_detection(dark, "cd" * 32, det, tmp_path) is None
    assert cached_detection(dark, "cd" * 32, det, tmp_path) is None
    assert len(_Counting.calls) == 2
    (entry,) = (tmp_path / "landmarks").rglob("cdcd*.json")
    assert json.loads(entry.read_text()) == {"found": False}
    entry.write_text("{damaged")  # a damaged entry is detected again, not trusted
    assert cached_detection(dark, "cd" * 32, det, tmp_path) is None
    assert len(_Counting.calls) == 3
    other = _Counting(upsample=2)  # other settings: other entries
    cached_detection(bright, "ab" * 32, other, tmp_path)
    assert len(_Counting.calls) == 4


def test_detected_rows_are_a_landmark_csv_the_disk_reader_takes(tmp_path):
    """detect_files' table, written as `shbmm landmarks` writes it, is read by [data]
    landmarks: a found face's 68 points, a miss skipped with its reason, an unreadable file."""
    root = tmp_path / "Y"
    D.write_pgm(root / "yaleB01" / "yaleB01_P00A+000E+00.pgm", np.full((16, 16), 200.0))
    D.write_pgm(root / "yaleB01" / "yaleB01_P00A+010E+00.pgm", np.zeros((16, 16)))
    bad = root / "yaleB01" / "yaleB01_P00A-010E+00.pgm"
    bad.write_bytes(b"P5\n16 16\n255\n")
    from shbmm.data.detect import image_files

    table = detect_files(image_files(root), root, _Counting(), cache=tmp_path / "c")
    assert table["found"].tolist() == [True, False, False]  # sorted: A+000, A+010, A-010
    assert table.loc[2, "reason"].startswith("read: ")
    assert table.loc[1, "reason"].startswith("no face found by dlib hog detector")
    table.to_csv(tmp_path / "lm.csv", index=False)
    rows, skipped = disk_table(DataSource("yaleb-folder", root, str(tmp_path / "lm.csv")))
    assert rows["illumination"].tolist() == ["A+000E+00"] and rows["landmark_set"][0] == "ibug68"
    np.testing.assert_array_equal(rows["landmarks"][0], np.arange(136.0).reshape(68, 2))
    why = {s["image"]: s["reason"] for s in skipped}
    assert why["yaleB01/yaleB01_P00A+010E+00.pgm"].startswith("landmarks: no face found by")
    assert why["yaleB01/yaleB01_P00A-010E+00.pgm"].startswith("read: ")


@pytest.mark.slow
def test_dlib_finds_a_front_lit_render_near_the_truth_and_misses_a_dark_one():
    pytest.importorskip("dlib")
    rs, _, truth = D.renders(0, "yaleb", "frontal", ["A+000E+00", "A-110E+65"])
    found = Detector().detect(rs[0].image)
    assert found is not None and found.points.shape == (68, 2) and found.faces == 1
    px, share = landmark_error(found.points, truth)
    assert share < 0.15, (px, share)  # 300-W's measure; measured 0.075 (2.6 px)
    left, top, right, _ = found.box
    inside = (truth[:, 0] > left - 5) & (truth[:, 0] < right + 5) & (truth[:, 1] > top - 5)
    assert inside[np.isfinite(truth).all(1)].mean() > 0.9
    assert Detector().detect(rs[1].image) is None  # lit from 110° behind: not found, not guessed


def test_detected_landmarks_in_a_folder_are_pooled_per_pose_without_the_jaw(tmp_path):
    """[data] landmarks = "detect": each file detected (here by a stand-in), the jaw line hidden
    (contour = false, the default with detect), a dark image given its pose's median."""
    root = tmp_path / "Y"
    for ill, level in (("A+000E+00", 200.0), ("A+010E+00", 150.0), ("A-110E+65", 0.0)):
        D.write_pgm(root / "yaleB01" / f"yaleB01_P00{ill}.pgm", np.full((16, 16), level))
    src = DataSource("yaleb-folder", root, "detect", detector=_Counting(), pooling="subject-pose")
    rows, skipped = disk_table(dataclasses.replace(src, contour=False), cache=tmp_path / "c")
    assert skipped == [] and len(rows) == 3
    assert rows.attrs["landmarks"] == {"detected": 2, "not_found": 1, "outliers": 0, "pooled": 1}
    want = np.arange(136.0).reshape(68, 2)
    want[:17] = np.nan
    for lm in rows["landmarks"]:  # one set for the pose, the dark image's too
        np.testing.assert_array_equal(lm, want)
    alone, skipped = disk_table(dataclasses.replace(src, pooling="image"), cache=tmp_path / "c")
    assert len(alone) == 2 and np.isfinite(alone["landmarks"][0]).all()  # contour kept
    assert [s["image"] for s in skipped] == ["yaleB01/yaleB01_P00A-110E+65.pgm"]
