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
    with pytest.raises(ValueError, match=r"bad\.csv, row 3: unknown landmark name 'nose'"):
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
    with pytest.raises(ValueError, match=r"num\.csv, row 2: u and v must be numbers"):
        read_landmarks(n, NAMES)
