"""Yale B and CMU-PIE file names as image-table rows."""

import numpy as np
import pytest

from shbmm.data.folders import parse_yale_name, pie_files, yale_files


def test_yale_names_parse_as_reference_md_says():
    r = parse_yale_name("yaleB03_P06A+035E+40.pgm")
    assert r == {
        "subject": "yaleB03",
        "pose": "P06",
        "illumination": "A+035E+40",
        "kind": "single",
        "azimuth": 35.0,
        "elevation": 40.0,
        "subset": 3,
    }
    amb = parse_yale_name("yaleB11_P00_Ambient.pgm")
    assert amb["kind"] == "ambient" and amb["illumination"] == "ambient" and amb["subset"] == 0
    assert parse_yale_name("yaleB03_P00A-130E+20.pgm")["subset"] == 5
    assert parse_yale_name("yaleB03_P00A+000E+00.pgm")["subset"] == 1
    assert parse_yale_name("yaleB03_P00A+001E+00.pgm")["subset"] == -1  # not one of the 64
    assert parse_yale_name("yaleB03_P00.info") is None and parse_yale_name("face.pgm") is None


def test_yale_folder_lists_images_and_rejects_odd_names(tmp_path):
    for name in (
        "yaleB01/yaleB01_P00A+000E+00.pgm",
        "yaleB01/yaleB01_P00_Ambient.pgm",
        "yaleB02/yaleB02_P00A-110E+65.pgm",
        "yaleB02/yaleB02_P00A+010E+00.pgm.bad",
        "yaleB02/yaleB02_P00A+011E+00.pgm",
        "yaleB02/notes.pgm",
        "yaleB02/yaleB02_P00.info",
    ):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    table, rejected = yale_files(tmp_path)
    assert sorted(table["file"]) == [
        "yaleB01/yaleB01_P00A+000E+00.pgm",
        "yaleB01/yaleB01_P00_Ambient.pgm",
        "yaleB02/yaleB02_P00A-110E+65.pgm",
    ]
    why = {r["image"]: r["reason"] for r in rejected}
    assert set(why) == {
        "yaleB02/yaleB02_P00A+010E+00.pgm.bad",
        "yaleB02/yaleB02_P00A+011E+00.pgm",
        "yaleB02/notes.pgm",
    }
    assert "marked bad" in why["yaleB02/yaleB02_P00A+010E+00.pgm.bad"]
    assert "not one of the 64" in why["yaleB02/yaleB02_P00A+011E+00.pgm"]
    with pytest.raises(ValueError, match="expected a folder"):
        yale_files(tmp_path / "none")


def test_pie_names_by_pattern_with_camera_map_and_ambient(tmp_path):
    for name in ("04000_27_11.png", "04000_05_01.png", "04001_22_03.png", "readme.png"):
        (tmp_path / name).write_bytes(b"x")
    table, rejected = pie_files(tmp_path, poses={"27": "frontal", "05": "side"})
    rows = {r.file: r for r in table.itertuples()}
    front = rows["04000_27_11.png"]
    assert front.pose == "frontal" and front.illumination == "f11"
    assert rows["04000_05_01.png"].kind == "ambient" and rows["04001_22_03.png"].pose == "c22"
    assert np.isnan(rows["04000_27_11.png"].azimuth) and rows["04001_22_03.png"].subject == "04001"
    assert [r["image"] for r in rejected] == ["readme.png"]
    custom, _ = pie_files(tmp_path, pattern=r"(?P<subject>\d+)_(?P<camera>\d+)_(?P<flash>1\d)")
    assert list(custom["file"]) == ["04000_27_11.png"]
    with pytest.raises(ValueError, match="named groups subject, camera and flash"):
        pie_files(tmp_path, pattern=r"(?P<subject>\d+)_(\d+)")
    with pytest.raises(ValueError, match="not a regular expression"):
        pie_files(tmp_path, pattern="(")
