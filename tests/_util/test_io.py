"""Atomic writes and 8-bit PNG images."""

import os
import platform
import re
import stat
import struct
import subprocess
import sys
import zlib
from pathlib import Path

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


# --- image sizes from headers, and output paths checked before any work -------------------
# (new names are imported inside the tests, so that the file runs against older code too)


def _chunk(kind: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(kind + data) & 0xFFFFFFFF
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def _absurd(kind: str, side: int = 100_000) -> bytes:
    """A small file whose header claims a ``side`` x ``side`` image."""
    if kind == "png":
        ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
        idat = zlib.compress(b"\0" * 1000)
        return (
            b"\x89PNG\r\n\x1a\n"
            + _chunk(b"IHDR", ihdr)
            + _chunk(b"IDAT", idat)
            + _chunk(b"IEND", b"")
        )
    if kind == "jpeg":  # a real JPEG whose start-of-frame segment is patched
        data = bytearray(cv2.imencode(".jpg", np.full((16, 16), 90, np.uint8))[1].tobytes())
        i = data.index(b"\xff\xc0")
        data[i + 5 : i + 9] = struct.pack(">HH", min(side, 65535), min(side, 65535))
        return bytes(data)
    if kind == "bmp":
        data = bytearray(cv2.imencode(".bmp", np.full((4, 4), 90, np.uint8))[1].tobytes())
        data[18:26] = struct.pack("<ii", side, side)
        return bytes(data)
    if kind == "tiff":  # header, one IFD with ImageWidth and ImageLength as LONG
        ifd = (
            struct.pack("<H", 2)
            + struct.pack("<HHII", 256, 4, 1, side)
            + struct.pack("<HHII", 257, 4, 1, side)
            + struct.pack("<I", 0)
        )
        return b"II*\x00" + struct.pack("<I", 8) + ifd
    if kind == "pgm":
        return f"P5\n# a comment\n{side} {side}\n255\n".encode() + b"\0" * 64
    if kind == "webp":
        vp8x = b"VP8X" + struct.pack("<I", 10) + b"\0" * 4 + (side - 1).to_bytes(3, "little") * 2
        return b"RIFF" + struct.pack("<I", 4 + len(vp8x)) + b"WEBP" + vp8x
    raise ValueError(kind)


KINDS = ["png", "jpeg", "bmp", "tiff", "pgm", "webp"]


@pytest.mark.parametrize("kind", KINDS)
def test_image_size_is_read_from_the_header(tmp_path, kind):
    from shbmm._util.io import image_size

    img = (np.arange(37 * 53) % 251).astype(np.uint8).reshape(37, 53)
    ext = {"jpeg": ".jpg", "tiff": ".tif"}.get(kind, f".{kind}")
    p = tmp_path / f"i{ext}"
    assert cv2.imwrite(str(p), img)
    assert tuple(image_size(p)) == (53, 37)
    q = tmp_path / f"absurd{ext}"
    q.write_bytes(_absurd(kind))
    side = 65535 if kind == "jpeg" else 100_000
    assert tuple(image_size(q)) == (side, side)
    r = tmp_path / "unknown.bin"
    r.write_bytes(b"not an image header")
    assert image_size(r) is None


@pytest.mark.parametrize("kind", KINDS)
def test_an_absurd_header_is_refused_before_decoding(tmp_path, kind):
    p = tmp_path / f"absurd.{kind}"
    p.write_bytes(_absurd(kind))
    # before: OpenCV's assertion (cv2.error, a traceback), a huge allocation or "not readable"
    with pytest.raises(ValueError) as e:
        read_png(p)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{p}: image of ")
    assert "(by its header), more than the 4096 pixels per side read" in msg


def test_an_image_beyond_the_side_limit_is_refused_header_or_not(tmp_path):
    from shbmm._util.io import MAX_IMAGE_SIDE, check_image_file

    wide = np.zeros((1, MAX_IMAGE_SIDE + 1), np.uint8)
    p = tmp_path / "wide.png"
    assert cv2.imwrite(str(p), wide)
    with pytest.raises(ValueError, match=rf"wide\.png: image of {MAX_IMAGE_SIDE + 1} x 1 pixels"):
        check_image_file(p)
    q = tmp_path / "wide.ras"  # Sun raster: a format whose header is not parsed here
    assert cv2.imwrite(str(q), wide)
    assert check_image_file(q) == q  # passes the header check ...
    with pytest.raises(ValueError, match=rf"wide\.ras: image of {MAX_IMAGE_SIDE + 1} x 1 .*decod"):
        read_png(q)  # ... and is refused once decoded
    assert read_png(p, max_side=MAX_IMAGE_SIDE + 1).shape == (1, MAX_IMAGE_SIDE + 1)


def test_check_output_refuses_files_folders_and_unwritable_places(tmp_path):
    from shbmm._util.io import check_output

    a_file = tmp_path / "taken"
    a_file.write_text("x")
    cases = [  # (arguments, the start of the one-line message)
        (dict(path=a_file), f"--out: {a_file} is an existing file, not a folder"),
        (
            dict(path=a_file / "sub"),
            f"--out: {a_file / 'sub'} cannot be created: {a_file} is a file, not a folder",
        ),
        (
            dict(path=tmp_path, folder=False, key="--baseline"),
            f"--baseline: {tmp_path} is an existing folder, not a file",
        ),
    ]
    if Path("/proc/self").is_dir():  # not writable even for root
        cases.append((dict(path="/proc/shbmm-out/x"), "--out: /proc/shbmm-out/x is not writable"))
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=re.escape(message)) as e:
            check_output(**kwargs)
        assert "\n" not in str(e.value)
    new = tmp_path / "new" / "deeper"
    assert check_output(new) == new and not (tmp_path / "new").exists()  # nothing is created
    assert check_output(tmp_path) == tmp_path and sorted(tmp_path.iterdir()) == [a_file]
    assert check_output(tmp_path / "m.npz", folder=False) == tmp_path / "m.npz"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_check_output_refuses_a_read_only_folder(tmp_path):
    from shbmm._util.io import check_output

    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    with pytest.raises(ValueError, match="is not writable"):
        check_output(ro / "out")


def test_a_corrupt_image_is_one_line_and_the_codec_prints_nothing(tmp_path, capfd):
    good = write_png(tmp_path / "good.png", np.add.outer(np.arange(64), np.arange(64)) * 1.0)
    data = bytearray(good.read_bytes())
    data[60:120] = b"\x07" * 60  # inside IDAT: libpng finds bad filter bytes or a bad CRC
    bad = tmp_path / "bad.png"
    bad.write_bytes(bytes(data))
    capfd.readouterr()
    with pytest.raises(ValueError) as e:
        read_png(bad)
    assert str(e.value).startswith(f"{bad}: not a readable image file") and "\n" not in str(e.value)
    assert capfd.readouterr().err == ""  # before: libpng's own line on stderr, then the error
    assert read_png(good).shape == (64, 64) and capfd.readouterr().err == ""


@pytest.mark.slow
def test_scratch_arrays_are_nameless_maps_whose_pages_can_be_released(tmp_path):
    from shbmm._util.io import release, scratch_array

    def resident_mb():
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    a = scratch_array((2000, 25_000), np.float32, tmp_path / "s")
    assert isinstance(a, np.memmap) and a.shape == (2000, 25_000) and not a.any()
    assert list((tmp_path / "s").iterdir()) == []  # unlinked at once: nothing to clean up
    release(a)  # the pages any() read
    before = resident_mb()
    a[:] = 2.5  # 200 MB written
    assert resident_mb() - before > 150
    release(a[10:20])  # a view releases its whole map
    assert resident_mb() - before < 20
    assert float(a[1999, 24_999]) == 2.5 and float(a.sum(dtype=np.float64)) == 2.5 * a.size
    release(np.ones(3))  # not a map: nothing happens
    from shbmm._util.io import is_mapped

    assert is_mapped(a) and is_mapped(np.asarray(a)[5:]) and not is_mapped(np.ones(3))
    assert not is_mapped(np.asarray(a)[[1, 2]])  # fancy indexing copies


def test_no_hugepage_advice_turns_numpys_switch_off():
    from shbmm._util.io import no_hugepage_advice

    core = np._core if np.lib.NumpyVersion(np.__version__) >= "2.0.0" else np.core  # 1.x: core
    switch = core.multiarray._set_madvise_hugepage
    before = switch(True)
    try:
        no_hugepage_advice()
        assert switch(True) is False  # the value it had: off
    finally:
        switch(before)


def test_no_leak_restart_raises_lokys_threshold_only(monkeypatch):
    """A worker holding the model is not called leaky by loky (its threshold raised, never
    lowered); without the private setting nothing happens."""
    from joblib.externals.loky import process_executor as pe

    from shbmm._util.io import no_leak_restart

    monkeypatch.setattr(pe, "_MAX_MEMORY_LEAK_SIZE", int(3e8))
    no_leak_restart()
    assert pe._MAX_MEMORY_LEAK_SIZE == 4 << 30
    monkeypatch.setattr(pe, "_MAX_MEMORY_LEAK_SIZE", 8 << 30)
    no_leak_restart()
    assert pe._MAX_MEMORY_LEAK_SIZE == 8 << 30
    monkeypatch.delattr(pe, "_MAX_MEMORY_LEAK_SIZE")
    no_leak_restart()  # a loky without it: no error
    assert not hasattr(pe, "_MAX_MEMORY_LEAK_SIZE")


_FAULTS = """
import resource, sys
import numpy as np
from shbmm._util.io import keep_freed_memory, no_hugepage_advice
no_hugepage_advice()  # as in a worker: 4 kB pages, one fault each
if sys.argv[1] == "keep":
    assert keep_freed_memory()
np.ones(1 << 23)  # 64 MB (past malloc's own adaptive threshold, 32 MB at most): once first
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    np.ones(1 << 23)  # allocated, touched, freed
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.slow
@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_keep_freed_memory_reuses_pages_instead_of_faulting_new_ones():
    """Ten 64 MB arrays made and freed: ~164,000 page faults by malloc's defaults, a few with
    it (a fresh process each, so the test process's malloc is left alone)."""
    faults = {}
    for mode in ("default", "keep"):
        out = subprocess.run(
            [sys.executable, "-c", _FAULTS, mode], check=True, capture_output=True, text=True
        )
        faults[mode] = int(out.stdout)
    assert faults["default"] > 50_000 and faults["keep"] < 1_000, faults


@pytest.mark.parametrize("version", ["1.26.4", "2.4.6"])
def test_no_hugepage_advice_finds_numpys_switch_in_either_layout(monkeypatch, version):
    """numpy 1.x keeps the switch in numpy.core (its numpy._core is a stub without multiarray:
    every command crashed there beside bob.bio.base's numpy pin); numpy 2 in numpy._core."""
    from types import SimpleNamespace

    import numpy as np

    import shbmm._util.io as io_mod

    calls = []
    switch = SimpleNamespace(_set_madvise_hugepage=calls.append)
    old = version.startswith("1.")
    fake = SimpleNamespace(
        __version__=version,
        lib=SimpleNamespace(NumpyVersion=np.lib.NumpyVersion),
        _core=SimpleNamespace() if old else SimpleNamespace(multiarray=switch),
        core=SimpleNamespace(multiarray=switch) if old else SimpleNamespace(),
    )
    monkeypatch.setattr(io_mod, "np", fake)
    io_mod.no_hugepage_advice()
    assert calls == [False]


def _with_exif_orientation(jpeg: bytes, orientation: int, order: str = "big") -> bytes:
    """A JPEG's bytes with an APP1 Exif segment whose IFD0 holds the orientation tag."""
    b = "big" if order == "big" else "little"
    head = b"MM" if order == "big" else b"II"
    entry = (0x0112).to_bytes(2, b) + (3).to_bytes(2, b) + (1).to_bytes(4, b)
    entry += orientation.to_bytes(2, b) + b"\x00\x00"
    tiff = head + (42).to_bytes(2, b) + (8).to_bytes(4, b) + (1).to_bytes(2, b) + entry
    tiff += (0).to_bytes(4, b)
    body = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + (len(body) + 2).to_bytes(2, "big") + body + jpeg[2:]


@pytest.mark.parametrize("orientation", [1, 2, 3, 4, 5, 6, 7, 8])
@pytest.mark.parametrize("order", ["big", "little"])
def test_a_jpeg_is_read_upright_whatever_its_exif_orientation(tmp_path, orientation, order):
    """Issue 26 §4: a photograph stored sideways with orientation 6 was fitted sideways."""
    import cv2

    from shbmm._util.io import exif_orientation, read_png, upright

    up = np.zeros((40, 64), np.uint8)
    up[4:12, 4:24] = 255  # a bright block at the top left: any turn moves it
    stored = {
        1: up,
        2: up[:, ::-1],
        3: up[::-1, ::-1],
        4: up[::-1],
        5: up.T,
        6: np.rot90(up, 1),
        7: up[::-1, ::-1].T,
        8: np.rot90(up, -1),
    }[orientation]
    np.testing.assert_array_equal(upright(stored, orientation), up)
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(stored), [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    data = _with_exif_orientation(buf.tobytes(), orientation, order)
    assert exif_orientation(data) == orientation
    (tmp_path / "photo.jpg").write_bytes(data)
    seen = read_png(tmp_path / "photo.jpg")
    assert seen.shape == up.shape and np.abs(seen - up).mean() < 2.0


def test_an_image_without_exif_is_as_stored():
    from shbmm._util.io import exif_orientation

    assert exif_orientation(b"\x89PNG\r\n\x1a\n") == 1
    assert exif_orientation(b"\xff\xd8\xff\xdb\x00\x04\x00\x00\xff\xda") == 1  # no APP1
    assert exif_orientation(b"\xff\xd8\xff\xe1\x00\x0aExif\x00\x00XX") == 1  # malformed
