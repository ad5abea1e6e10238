"""The manifest CSV adapter: columns, defaults and its one-line errors."""

import numpy as np
import pytest

from shbmm.data.manifest import manifest_files

HEAD = "path,subject,pose,illumination"


def _write(tmp_path, text):
    p = tmp_path / "m.csv"
    p.write_text(text)
    return p


def test_defaults_and_optional_columns(tmp_path):
    t = manifest_files(
        _write(
            tmp_path,
            f"{HEAD},azimuth,x0,y0\na.png,p1,front,ambient,,1,2\nb.png,p1,front,lamp3,30,3,4\n",
        )
    )
    assert list(t["kind"]) == ["ambient", "single"] and list(t["subset"]) == [0, 0]
    assert np.isnan(t["azimuth"][0]) and t["azimuth"][1] == 30 and list(t["x0"]) == [1, 3]
    assert list(t["row"]) == [2, 3] and list(t["file"]) == ["a.png", "b.png"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("path,subject\na,b\n", "lacks the column.s. \\['pose', 'illumination'\\]"),
        (f"{HEAD}\n", "a manifest without rows"),
        (f"{HEAD}\na.png,,front,l\n", "row 2: subject: empty cell"),
        (f"{HEAD},kind\na.png,s,front,l,flash\n", "row 2: kind: unknown 'flash'"),
        (f"{HEAD},azimuth\na.png,s,front,l,east\n", "row 2: azimuth: expected a number"),
        (f"{HEAD}\na.png,s,front,l\na.png,s,front,m\n", "row 3: path: 'a.png' listed twice"),
    ],
)
def test_errors_name_the_manifest_and_row(tmp_path, text, message):
    with pytest.raises(ValueError, match=message) as exc:
        manifest_files(_write(tmp_path, text))
    assert "m.csv" in str(exc.value)
