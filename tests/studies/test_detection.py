"""The detector's accuracy study on renders: rows per image against the projected truth."""

import numpy as np
import pytest

from shbmm.studies.detection import detection_accuracy, detection_summary

pytestmark = pytest.mark.slow
pytest.importorskip("dlib")


def test_a_front_lit_face_is_found_near_the_truth_and_a_back_lit_one_is_not():
    rows = detection_accuracy(
        "yaleb", subjects=[0], illuminations=["A+000E+00", "A+005E+10", "A-110E+65"]
    )
    assert rows["found"].tolist() == [True, True, False]
    found = rows[rows["found"]]
    assert (found["error_iod"] < 0.15).all() and (found["iod_px"] > 25).all()
    assert np.isnan(rows["error_iod"].iloc[2])  # not found: no error, not a guess
    # the pose's pooled landmarks: the median of the two found faces, as near the truth
    assert rows["pooled_iod"].nunique() == 1 and rows["pooled_iod"].iloc[0] < 0.15
    summary = detection_summary(rows)
    assert summary["images"].sum() == 3
    assert summary.set_index("subset").loc[1, "found"] == 1.0  # A+000E+00, A+005E+10
    assert summary.set_index("subset").loc[5, "found"] == 0.0  # A-110E+65


def test_a_larger_render_is_measured_in_its_own_pixels():
    small = detection_accuracy("yaleb", subjects=[0], illuminations=["A+000E+00"])
    large = detection_accuracy("yaleb", subjects=[0], illuminations=["A+000E+00"], side=256)
    assert large["iod_px"].iloc[0] == pytest.approx(2 * small["iod_px"].iloc[0], rel=0.02)
