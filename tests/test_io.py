"""Atomic writes and 8-bit PNG images."""

import os
import stat

import cv2
import numpy as np
import pytest

from shbmm._util.io import atomic_write, read_png, write_png


@pytest.fixture
def umask():
    """Set the process umask for one test (returns a setter), restore it afterwards."""
    old = os.umask(0o022)
    try:
        yield os.umask
    finally:
        os.umask(old)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"\x00\x01binary", b"\x00\x01binary"),
        ("grün ✓\n", "grün ✓\n".encode()),
        (lambda fh: (fh.write(b"from "), fh.write(b"a callable")), b"from a callable"),
        (b"", b""),
    ],
    ids=["bytes", "str-utf8", "callable", "empty"],
)
def test_atomic_write_content(tmp_path, content, expected):
    path = tmp_path / "new" / "sub" / "f.bin"  # folders are created
    assert atomic_write(path, content) == path
    assert path.read_bytes() == expected
    assert atomic_write(str(path), b"replaced") == path  # str paths, and overwrites
    assert path.read_bytes() == b"replaced"
    assert sorted(p.name for p in path.parent.iterdir()) == ["f.bin"]


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_atomic_write_mode_honours_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    path = atomic_write(tmp_path / "f.txt", "x")
    assert stat.S_IMODE(path.stat().st_mode) == mode  # as open() would, not mkstemp's 0600
    assert os.umask(mask) == mask  # and the umask is left as it was


def test_atomic_write_leaves_old_file_and_no_temp_file_when_the_writer_fails(tmp_path):
    path = tmp_path / "results.json"
    path.write_text("old")

    def writer(fh):
        fh.write(b"half of the new")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(path, writer)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]
    with pytest.raises(KeyboardInterrupt):  # an interrupted run too

        def interrupted(fh):
            raise KeyboardInterrupt

        atomic_write(tmp_path / "new.npz", interrupted)
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_png_round_trip_is_exact_on_integer_levels(tmp_path):
    img = np.arange(256, dtype=np.float32).reshape(16, 16)
    p = write_png(tmp_path / "grey.png", img)
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = read_png(p)
    assert back.dtype == np.float32 and back.shape == (16, 16)
    np.testing.assert_array_equal(back, img)


def test_png_values_are_rounded_and_clipped(tmp_path):
    img = np.array([[12.4, 12.6, -5.0, 300.0], [0.49, 254.51, 255.0, 1e9]])
    back = read_png(write_png(tmp_path / "r.png", img))
    np.testing.assert_array_equal(back, [[12, 13, 0, 255], [0, 255, 255, 255]])


def test_colour_png_is_read_as_grey(tmp_path):
    img = np.zeros((4, 5, 3))
    img[..., :] = 80.0  # equal channels: every grey conversion gives 80
    img[0, 0] = (0, 0, 255)  # OpenCV order B, G, R: pure red
    back = read_png(write_png(tmp_path / "c.png", img))
    assert back.shape == (4, 5)
    assert back[1:, :].tolist() == np.full((3, 5), 80.0).tolist()
    assert back[0, 0] == pytest.approx(0.299 * 255, abs=1)  # ITU-R 601 luma of red


def test_sixteen_bit_png_is_scaled_to_eight_bit_levels(tmp_path):
    levels = np.array([[0, 1, 128, 255]], dtype=np.uint16)
    p = tmp_path / "deep.png"
    assert cv2.imwrite(str(p), levels * 257)
    np.testing.assert_allclose(read_png(p), levels, atol=1e-4)


@pytest.mark.parametrize("kind", ["text", "empty", "missing", "folder", "truncated"])
def test_read_png_on_a_non_image_names_the_file(tmp_path, kind):
    p = tmp_path / f"{kind}.png"
    if kind == "text":
        p.write_text("subject,pose\n")
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "folder":
        p.mkdir()
    elif kind == "truncated":
        full = write_png(tmp_path / "full.png", np.full((32, 32), 7.0)).read_bytes()
        p.write_bytes(full[:20])
    with pytest.raises(ValueError, match=rf"{kind}\.png: not a readable image file"):
        read_png(p)
