"""Checked archives and cache entry stores (shbmm._util.store): checksums, refusals in one
line, hex-key paths, stale temporaries, locks."""

import json
import os
import re
import time

import numpy as np
import pytest


def test_checked_npz_round_trip_and_checksum(tmp_path):
    from shbmm._util.store import array_sha256, load_checked_npz, save_checked_npz

    arrays = {"a": np.arange(6.0).reshape(2, 3), "s": np.array("text"), "b": np.bool_(True)}
    p = save_checked_npz(tmp_path / "x.npz", arrays)
    back = load_checked_npz(p)
    assert set(back) == set(arrays)
    for k in arrays:
        np.testing.assert_array_equal(back[k], arrays[k])
    with np.load(p) as z:
        assert str(z["sha256"]) == array_sha256(arrays)
    # the digest sees names, dtypes, shapes and bytes
    variants = [
        {**arrays, "a": arrays["a"].astype(np.float32)},
        {**arrays, "a": arrays["a"].T},
        {**arrays, "a": arrays["a"].reshape(3, 2)},
        {"c": arrays["a"], "s": arrays["s"], "b": arrays["b"]},
    ]
    variants.append({**arrays, "b": np.array([True])})  # a 0-d array is not its 1-d view
    assert len({array_sha256(v) for v in variants} | {array_sha256(arrays)}) == 6
    assert array_sha256(dict(reversed(list(arrays.items())))) == array_sha256(arrays)
    with pytest.raises(ValueError, match=r"^arrays: the key 'sha256' is reserved"):
        save_checked_npz(tmp_path / "y.npz", {"sha256": np.zeros(1)})
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.npz"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "kind", ["missing", "empty", "truncated", "text", "npy", "pickle", "altered", "unchecked"]
)
def test_load_checked_npz_refuses_bad_files_in_one_line(kind, tmp_path):
    import gc

    from shbmm._util.store import load_checked_npz, save_checked_npz

    p = tmp_path / "e.npz"
    good = {"x": np.arange(1000.0)}
    if kind != "missing":
        save_checked_npz(p, good)
    if kind == "empty":
        p.write_bytes(b"")
    elif kind == "truncated":
        p.write_bytes(p.read_bytes()[:300])
    elif kind == "text":
        p.write_text("hello")
    elif kind == "npy":
        np.save(tmp_path / "e.npy", good["x"])
        (tmp_path / "e.npy").rename(p)
    elif kind == "pickle":
        np.savez(p, x=np.array([{"a": 1}], dtype=object))
    elif kind == "altered":
        data = bytearray(p.read_bytes())
        data[2000] ^= 0x04  # inside the stored array
        p.write_bytes(bytes(data))
    elif kind == "unchecked":
        np.savez(p, **good)
    key = {"unchecked": "sha256"}.get(kind, "(<file>|sha256)")
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: {key}: ") as info:
        load_checked_npz(p)
    assert "\n" not in str(info.value)
    gc.collect()  # filterwarnings=error: a leaked file handle (ResourceWarning) fails here
    if kind == "unchecked":
        np.testing.assert_array_equal(load_checked_npz(p, checksum=False)["x"], good["x"])


def test_checked_arrays_round_trip_layout_and_checksum(tmp_path):
    from shbmm._util.store import MAGIC, array_crc32, load_checked_arrays, save_checked_arrays

    arrays = {
        "a": np.arange(6.0).reshape(2, 3),
        "s": np.array("naïve"),
        "b": np.bool_(True),
        "f": np.arange(5, dtype=np.float32)[::2],
        "e": np.zeros((0, 3), np.int16),
    }
    p = save_checked_arrays(tmp_path / "x.arrays", arrays)
    back = load_checked_arrays(p)
    assert list(back) == list(arrays)
    for k, a in arrays.items():
        assert back[k].dtype == a.dtype and back[k].shape == a.shape
        np.testing.assert_array_equal(back[k], a)
    back["a"][0, 0] = 7.0  # writable, as the arrays of an .npz are
    raw = p.read_bytes()
    n = int.from_bytes(raw[8:16], "little")
    header = json.loads(raw[16 : 16 + n])
    assert raw[:8] == MAGIC
    assert [row[5] for row in header["arrays"]] == [array_crc32({k: a}) for k, a in arrays.items()]
    variants = [
        {**arrays, "a": arrays["a"].T},
        {**arrays, "a": arrays["a"].astype(np.float32)},
        {"A": arrays["a"]},
        {**arrays, "f": arrays["f"] + 1},
    ]  # shape, dtype, name, bytes
    assert len({array_crc32(v) for v in variants} | {array_crc32(arrays)}) == 5
    start = -(-(16 + n) // 64) * 64  # the documented layout, read here without the reader
    name, dtype, shape, offset, nbytes, _ = header["arrays"][0]
    a = np.frombuffer(raw, np.dtype(dtype), count=6, offset=start + offset).reshape(shape)
    assert name == "a" and nbytes == 48 and a.tolist() == arrays["a"].tolist()
    with pytest.raises(ValueError, match=r"^o: object arrays cannot be stored"):
        save_checked_arrays(tmp_path / "y.arrays", {"o": np.array([{}], dtype=object)})
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.arrays"]


def test_partial_read_reads_and_checks_only_the_arrays_it_keeps(tmp_path):
    from shbmm._util.store import load_checked_arrays, save_checked_arrays

    # 3 KB then 40 KB arrays: the second lies beyond the first 4 KB the reader starts with
    arrays = {"small": np.arange(400.0), "big": np.arange(5000.0), "s": np.array("x")}
    p = save_checked_arrays(tmp_path / "x.arrays", arrays)
    part = load_checked_arrays(p, skip=["big"])
    assert list(part) == ["small", "s"]
    np.testing.assert_array_equal(part["small"], arrays["small"])
    part["small"][0] = 1.0  # writable
    both = load_checked_arrays(p, skip=["small", "s"])
    np.testing.assert_array_equal(both["big"], arrays["big"])
    data = bytearray(p.read_bytes())
    at = data.rindex(np.float64(4999.0).tobytes())  # the last value of "big"
    data[at] ^= 0x01
    p.write_bytes(bytes(data))
    assert list(load_checked_arrays(p, skip=["big"])) == ["small", "s"]  # not read: not checked
    for skip in ((), ("small",)):  # read: refused, with the array's name
        with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: crc32: .*'big'"):
            load_checked_arrays(p, skip=skip)


@pytest.mark.slow
@pytest.mark.parametrize(
    "kind",
    ["missing", "empty", "truncated", "text", "npz", "altered", "header", "offset", "object"],
)
def test_load_checked_arrays_refuses_bad_files_in_one_line(kind, tmp_path):
    import gc

    from shbmm._util.store import load_checked_arrays, save_checked_arrays

    p = tmp_path / "e.arrays"
    good = {"x": np.arange(1000.0)}
    if kind != "missing":
        save_checked_arrays(p, good)
    data = bytearray(p.read_bytes()) if p.exists() else bytearray()
    n = int.from_bytes(data[8:16], "little") if data else 0
    if kind == "empty":
        data = b""
    elif kind == "truncated":
        data = data[:3000]
    elif kind == "text":
        data = b"hello"
    elif kind == "npz":
        np.savez(tmp_path / "e.npz", **good)
        data = (tmp_path / "e.npz").read_bytes()
    elif kind == "altered":
        data[2000] ^= 0x04  # inside the stored array
    elif kind in ("header", "offset", "object"):
        doc = json.loads(bytes(data[16 : 16 + n]))
        doc["arrays"][0][{"header": 2, "offset": 3, "object": 1}[kind]] = {
            "header": [999],
            "offset": 10**6,
            "object": "|O",
        }[kind]
        body = json.dumps(doc).encode()
        data = data[:8] + len(body).to_bytes(8, "little") + body + data[16 + n :]
    if kind != "missing":
        p.write_bytes(bytes(data))
    key = "crc32" if kind == "altered" else "<file>"
    with pytest.raises(ValueError, match=rf"^{re.escape(str(p))}: {key}: ") as info:
        load_checked_arrays(p)
    assert "\n" not in str(info.value)
    gc.collect()  # filterwarnings=error: a leaked file handle (ResourceWarning) fails here


def test_check_arrays_names_the_file_and_key(tmp_path):
    from shbmm._util.store import check_arrays

    spec = {"x": ("float32", (3,)), "y": ("float64", None), "s": ("U", ())}
    ok = {"x": np.zeros(3, np.float32), "y": np.array([1.0, np.nan]), "s": np.array("a")}
    check_arrays("f.npz", ok, spec, finite=("x",))
    for change, message in [
        ({"x": np.zeros(4, np.float32)}, "f.npz: x: expected shape (3,), got (4,)"),
        ({"x": np.zeros(3)}, "f.npz: x: expected dtype float32, got float64"),
        ({"y": np.zeros((2, 2))}, "f.npz: y: expected shape (k,), got (2, 2)"),
        ({"s": np.array(3)}, "f.npz: s: expected dtype U, got int64"),
        ({"x": np.array([0, np.inf, 0], np.float32)}, "f.npz: x: contains NaN or infinite"),
        (
            {"z": np.zeros(1)},
            "f.npz: <file>: expected the keys ['s', 'x', 'y'], missing [], unexpected ['z']",
        ),
    ]:
        with pytest.raises(ValueError) as info:
            check_arrays("f.npz", ok | change, spec, finite=("x",))
        assert str(info.value).startswith(message)
    with pytest.raises(ValueError, match=r"^f\.npz: y: contains infinite values$"):
        check_arrays("f.npz", ok | {"y": np.array([np.inf])}, spec, no_inf=("y",))
    with pytest.raises(ValueError, match=r"missing \['y'\]"):
        check_arrays("f.npz", {k: v for k, v in ok.items() if k != "y"}, spec)


def test_entry_store_paths_are_hex_keys_inside_the_cache(tmp_path):
    from shbmm._util.store import EntryStore, check_arrays

    store = EntryStore(tmp_path, "fits", 1)
    key = "ab" + "0" * 62
    assert store.path(key) == tmp_path / "fits" / "ab" / f"{key}.arrays"
    for bad in ["../" + "0" * 61, "AB" + "0" * 62, "0" * 63, "0" * 65, "/etc/passwd", 7]:
        with pytest.raises(ValueError, match=r"^key: expected 64 hex digits"):
            store.path(bad)
    assert store.read(key) == (None, None)  # absent
    assert store.write(key, {"v": np.arange(3)})
    arrays, problem = store.read(key)
    assert problem is None and arrays["v"].tolist() == [0, 1, 2]
    other = "cd" + "0" * 62  # an entry moved to another key's place is refused
    store.path(other).parent.mkdir(parents=True)
    store.path(key).rename(store.path(other))
    assert store.read(other)[0] is None and "meta: expected format 1" in store.read(other)[1]
    assert store.path(other).exists() and store.read(other, remove=True)[0] is None
    assert not store.path(other).exists()
    spec = {"v": ("int64", (3,)), "meta": ("U", ())}
    seen = []

    def check(p, a, skipped):
        seen.append(skipped)
        check_arrays(p, a, {k: v for k, v in spec.items() if k not in skipped})

    picky = EntryStore(tmp_path, "fits", 1, check=check)
    assert not picky.write(key, {"w": np.arange(3)})  # would not read back: not stored
    assert not store.path(key).exists()
    assert picky.write(key, {"v": np.arange(3)}) and picky.read(key)[1] is None
    arrays, problem = picky.read(key, skip=["v", "meta"])  # meta is always read and checked
    assert problem is None and list(arrays) == ["meta"] and seen[-1] == {"v"}


def test_entry_store_write_removes_only_its_own_entrys_temporaries(tmp_path):
    """A write under the key's lock removes what a killed writer of that entry left, and not
    another entry's temporaries or files that merely look alike."""
    from shbmm._util.store import EntryStore

    store = EntryStore(tmp_path, "fits", 1)
    key, other = "ab" + "0" * 62, "ab" + "1" * 62
    folder = store.path(key).parent
    folder.mkdir(parents=True)
    name = store.path(key).name
    mine = [folder / f".{name}.x1y2.tmp", folder / f".{name}.zz.tmp"]
    kept = [
        folder / f".{store.path(other).name}.x1.tmp",
        folder / f".{name}.x1.tmpx",
        folder / f"{name}.x1.tmp",
    ]
    for p in mine + kept:
        p.write_bytes(b"")
    assert store.write(key, {"v": np.arange(3)})
    assert not any(p.exists() for p in mine) and all(p.exists() for p in kept)


def test_stale_temporaries_only_old_and_only_atomic_writes_own(tmp_path):

    from shbmm._util.store import remove_stale_temporaries

    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    old, young, other = sub / ".e.npz.x1.tmp", sub / ".f.npz.y2.tmp", sub / "keep.tmp"
    for p in (old, young, other):
        p.write_bytes(b"")
    t = time.time() - 7200
    for p in (old, other):
        os.utime(p, (t, t))
    assert remove_stale_temporaries(tmp_path) == [old]
    assert young.exists() and other.exists()
    assert remove_stale_temporaries(tmp_path, older_than=-1) == [young]


@pytest.mark.slow
def test_file_lock_excludes_other_processes_and_dies_with_its_holder(tmp_path):
    import subprocess
    import sys

    from shbmm._util.store import file_lock

    lock = tmp_path / "locks" / "x.lock"
    probe = (
        "import fcntl, os, sys\nfd = os.open(sys.argv[1], os.O_RDWR)\ntry:\n"
        "    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)\n    print('free')\n"
        "except BlockingIOError:\n    print('held')\n"
    )

    def state():
        out = subprocess.run(
            [sys.executable, "-c", probe, str(lock)], capture_output=True, text=True, check=True
        )
        return out.stdout.strip()

    with file_lock(lock):
        assert state() == "held"
    assert state() == "free"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time\n"
            "fd = os.open(sys.argv[1], os.O_RDWR)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\nprint('ok', flush=True)\n"
            "time.sleep(60)\n",
            str(lock),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "ok"
    assert state() == "held"
    holder.kill()  # SIGKILL: the kernel drops the lock
    holder.wait()
    holder.stdout.close()
    assert state() == "free"


def test_file_lock_where_no_lock_file_can_be_made_locks_nothing(tmp_path):
    from shbmm._util.store import file_lock

    blocker = tmp_path / "locks"
    blocker.write_text("a file where the lock folder would be")
    with file_lock(blocker / "x.lock"):
        pass  # no error: the write that follows reports the real problem
    assert blocker.read_text().startswith("a file")


def test_a_lock_that_is_a_fifo_is_one_line_not_a_hang(tmp_path):
    """A FIFO in a lock's place hung the run forever (opening it waited for a writer)."""
    import subprocess
    import sys

    lock = tmp_path / "locks" / "fits-00.lock"
    lock.parent.mkdir()
    os.mkfifo(lock)
    probe = (
        "import sys\nfrom shbmm._util.store import file_lock\n"
        "try:\n    with file_lock(sys.argv[1]):\n        print('locked')\n"
        "except ValueError as exc:\n    print(exc)\n"
    )
    env = {**os.environ, "SHBMM_LOCK_TIMEOUT": "2"}
    out = subprocess.run(
        [sys.executable, "-c", probe, str(lock)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert (
        out.stdout
        == f"{lock}: lock: not a regular file (a FIFO or device in its place): remove it\n"
    )


def test_a_held_lock_times_out_with_one_line(tmp_path, monkeypatch):
    from shbmm._util.store import file_lock

    lock = tmp_path / "x.lock"
    monkeypatch.setenv("SHBMM_LOCK_TIMEOUT", "0.3")
    with file_lock(lock):  # flock: a second open file of this process waits like another's
        t = time.monotonic()
        with pytest.raises(TimeoutError) as info, file_lock(lock):
            pass
        assert 0.25 < time.monotonic() - t < 5
    msg = str(info.value)
    assert msg.startswith(f"{lock}: lock: held by another process for over 0.3 s; if no ")
    assert "remove the file" in msg and "SHBMM_LOCK_TIMEOUT" in msg and "\n" not in msg
    with file_lock(lock):  # released: taken at once
        pass
    monkeypatch.setenv("SHBMM_LOCK_TIMEOUT", "soon")
    with pytest.raises(ValueError, match="SHBMM_LOCK_TIMEOUT: expected a number > 0, got 'soon'"):
        with file_lock(lock):
            pass
