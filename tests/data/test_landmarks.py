import numpy as np
import pytest

from shbmm.data.landmarks import read_landmarks

NAMES = ["ex_r", "en_r", "prn", "c00"]


def test_name_u_v_table(tmp_path):
    p = tmp_path / "lm.csv"
    p.write_text("name,u,v\nprn,10.5,20\nex_r,1,2\n")
    got = read_landmarks(p, NAMES)
    assert np.allclose(got[[0, 2]], [[1, 2], [10.5, 20]]) and np.isnan(got[[1, 3]]).all()


def test_manifest_row_by_image(tmp_path):
    p = tmp_path / "manifest.csv"
    p.write_text(
        "path,image_id,lm_prn_u,lm_prn_v,lm_en_r_u,lm_en_r_v\n"
        "s0/a.png,a,1,2,3,\ns0/b.png,b,5,6,7,8\n"
    )
    assert np.allclose(read_landmarks(p, NAMES, image="x/b.png")[[1, 2]], [[7, 8], [5, 6]])
    a = read_landmarks(p, NAMES, image="a.png")
    assert a[2].tolist() == [1, 2] and np.isnan(a[1, 1])  # an empty cell is a hidden landmark


def test_errors_name_the_file_and_row(tmp_path):
    with pytest.raises(ValueError, match=r"missing\.csv: landmark file not found"):
        read_landmarks(tmp_path / "missing.csv", NAMES)
    p = tmp_path / "bad.csv"
    p.write_text("name,u,v\nprn,1,2\nnose,3,4\n")
    with pytest.raises(ValueError, match=r"bad\.csv: row 3: unknown landmark name 'nose'"):
        read_landmarks(p, NAMES)
    q = tmp_path / "cols.csv"
    q.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"cols\.csv: expected columns name,u,v"):
        read_landmarks(q, NAMES)
    m = tmp_path / "m.csv"
    m.write_text("path,lm_prn_u,lm_prn_v\na.png,1,2\nb.png,3,4\n")
    with pytest.raises(ValueError, match=r"0 rows match image .c\.png."):
        read_landmarks(m, NAMES, image="c.png")
    with pytest.raises(ValueError, match="needs the image"):
        read_landmarks(m, NAMES)
    n = tmp_path / "num.csv"
    n.write_text("name,u,v\nprn,x,2\n")
    with pytest.raises(ValueError, match=r"num\.csv: row 2: u and v must be numbers"):
        read_landmarks(n, NAMES)


def _one_line(exc_info) -> str:
    msg = str(exc_info.value)
    assert "\n" not in msg
    return msg


def test_a_name_given_twice_is_refused_naming_file_row_and_name(tmp_path):
    p = tmp_path / "twice.csv"
    p.write_text("name,u,v\nprn,1,2\nex_r,3,4\nprn,5,6\n")  # before: the last row won
    with pytest.raises(ValueError) as e:
        read_landmarks(p, NAMES)
    assert _one_line(e).endswith("twice.csv: row 4: landmark 'prn' given twice (first in row 2)")


def test_a_one_row_manifest_of_another_image_is_refused(tmp_path):
    p = tmp_path / "one.csv"
    p.write_text("path,image_id,lm_prn_u,lm_prn_v\ns0/side.png,side,1,2\n")
    with pytest.raises(ValueError) as e:  # before: its landmarks were used without a check
        read_landmarks(p, NAMES, image="data/s0/frontal.png")
    assert _one_line(e).endswith(
        "one.csv: row 2: is another image (path 's0/side.png', image_id 'side'), not 'frontal.png'"
    )
    only_id = tmp_path / "id.csv"
    only_id.write_text("image_id,lm_prn_u,lm_prn_v\nside,1,2\n")
    with pytest.raises(ValueError, match=r"id\.csv: row 2: is another image \(image_id 'side'\)"):
        read_landmarks(only_id, NAMES, image="frontal.png")
    # the row of this image (by file name, stem or path), or no image to check against: read
    for image in ("side.png", "elsewhere/side.png", "side"):
        assert read_landmarks(p, NAMES, image=image)[2].tolist() == [1, 2]
    assert read_landmarks(p, NAMES)[2].tolist() == [1, 2]
    bare = tmp_path / "bare.csv"  # no path or image_id column: nothing to check it against
    bare.write_text("lm_prn_u,lm_prn_v\n1,2\n")
    assert read_landmarks(bare, NAMES, image="frontal.png")[2].tolist() == [1, 2]


@pytest.mark.parametrize(
    ("text", "image", "message"),
    [
        ("path,lm_prn_u,lm_prn_v\n", "a.png", r"m\.csv: a manifest without rows"),
        (
            "path,lm_prn_u,lm_prn_v\na.png,1,x\n",
            "a.png",
            r"m\.csv: row 2: lm_prn_v: expected a number or an empty cell, got 'x'",
        ),
        ("path,lm_prn_u,lm_prn_u\na.png,1,2\n", "a.png", r"m\.csv: lm_prn_u: column given twice"),
        (
            "lm_prn_u,lm_prn_v\n1,2\n3,4\n",
            "a.png",
            r"m\.csv: a manifest with 2 rows needs a path or image_id column to pick a row",
        ),
        (
            "path,lm_prn_u,lm_prn_v\na.png,1,2\ns1/a.png,3,4\n",
            "a.png",
            r"m\.csv: 2 rows match image 'a\.png' \(expected 1\)",
        ),
    ],
    ids=["no rows", "not a number", "column twice", "no key column", "two rows"],
)
def test_bad_manifests_are_one_line_naming_file_and_row(tmp_path, text, image, message):
    p = tmp_path / "m.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=message) as e:
        read_landmarks(p, NAMES, image=image)
    _one_line(e)


def test_a_folder_is_not_a_landmark_file(tmp_path):
    with pytest.raises(ValueError, match=r"cannot be read|not a readable CSV"):
        read_landmarks(tmp_path, NAMES)
