"""Checked array files and the entry stores of the caches (fits, models).

A checked archive stores a checksum of its arrays (names, dtypes, shapes and bytes) and is
refused, when read, if truncated, empty, altered or unreadable, with one ConfigError line
naming it; no pickle, and the file is opened here (no handle outlives the call). Two layouts:

- ``.npz`` (:func:`save_checked_npz`, the SHA-256 of :func:`array_sha256` under the key
  ``sha256``), for files users open with ``numpy.load`` (models);
- a flat file (:func:`save_checked_arrays`): a JSON header then the raw arrays, read with one
  ``read`` and no per-array parsing, for the thousands of small cache entries a run reads. Each
  array has its own checksum, the CRC-32 of :func:`array_crc32`, so a reader can read and check
  only the arrays it needs (a Table-1 run needs neither the vertex samples nor the inlier flags
  of the fit entries). The check is against damage (a truncated, torn or bit-flipped file), not
  against tampering: CRC-32 finds every burst of up to 32 bits and other damage but for a
  chance of 2⁻³², faster than SHA-256 (hashing dominated a warm run's reading of its entries).

Writes go through the one atomic writer, :func:`shbmm._util.io.atomic_write`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import stat
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np

from shbmm._util.io import atomic_write, release, write_npz
from shbmm._util.validation import check_float, fail

__all__ = [
    "CHECKSUM_KEY",
    "LOCK_TIMEOUT",
    "LOCK_TIMEOUT_ENV",
    "STALE_SECONDS",
    "EntryStore",
    "array_crc32",
    "array_sha256",
    "check_arrays",
    "file_lock",
    "load_checked_arrays",
    "load_checked_npz",
    "lock_timeout",
    "remove_stale_temporaries",
    "save_checked_arrays",
    "save_checked_npz",
]

#: Key of a checked archive's SHA-256.
CHECKSUM_KEY = "sha256"
#: Age (seconds) after which a temporary file of :func:`atomic_write` is an orphan: a write takes
#: well under a second, so one this old belongs to a process that was killed mid-write.
STALE_SECONDS = 3600.0
#: First bytes of a :func:`save_checked_arrays` file; then the header's length (uint64, little
#: endian), the JSON header, and the arrays' bytes from the next multiple of :data:`_ALIGN`.
MAGIC = b"SHBMMAR3"
_ALIGN = 64


def array_sha256(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 of named arrays: each name, dtype, shape and C-order bytes, in name order.

    Parameters
    ----------
    arrays : mapping of str to array_like

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        a = np.ascontiguousarray(a)
        h.update(a.data)  # the buffer itself: no copy of a large model
        release(a)  # a memory map's pages read here, given back
    return h.hexdigest()


def array_crc32(arrays: Mapping[str, np.ndarray]) -> int:
    """CRC-32 of named arrays: each name, dtype, shape and C-order bytes, in name order (what
    :func:`array_sha256` hashes).

    Parameters
    ----------
    arrays : mapping of str to array_like

    Returns
    -------
    int
        In ``[0, 2**32)``.
    """
    crc = 0
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        crc = zlib.crc32(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode(), crc)
        crc = zlib.crc32(np.ascontiguousarray(a).data, crc)
    return crc


def save_checked_npz(
    path: str | os.PathLike, arrays: Mapping[str, np.ndarray], *, compress: bool = False
) -> Path:
    """Write ``arrays`` atomically as an ``.npz`` with their :func:`array_sha256` under
    :data:`CHECKSUM_KEY`; returns the path.

    Parameters
    ----------
    path : path-like
    arrays : mapping of str to ndarray
        No object arrays (they would need pickle); the key ``sha256`` is reserved.
    compress : bool
        Deflate the members (``numpy.savez_compressed``).
    """
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    if CHECKSUM_KEY in payload:
        fail(None, "arrays", f"the key {CHECKSUM_KEY!r} is reserved for the checksum")
    digest = np.array(array_sha256(payload))
    members = payload | {CHECKSUM_KEY: digest}  # memory maps' pages given back one by one
    return atomic_write(path, lambda fh: write_npz(fh, members, compress=compress))


def load_checked_npz(path: str | os.PathLike, *, checksum: bool = True) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, its checksum verified.

    Parameters
    ----------
    path : path-like
    checksum : bool
        Require the :data:`CHECKSUM_KEY` of :func:`save_checked_npz` (else it is verified only
        when present, for files written before checksums).

    Returns
    -------
    dict of str to ndarray
        The arrays, without the checksum.

    Raises
    ------
    ConfigError
        ``<path>: <file>: not a readable .npz archive (...)`` for a missing, empty, truncated or
        corrupt file (zip CRC, deflate or header errors), ``<path>: sha256: ...`` when the
        checksum is missing or does not match the arrays.
    """
    try:
        with open(path, "rb") as fh:
            z = np.load(fh, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                fail(path, "<file>", "not an .npz archive")
            with z:
                arrays = {k: z[k] for k in z.files}
    except ValueError as exc:
        if getattr(exc, "key", None) == "<file>":
            raise
        fail(path, "<file>", f"not a readable .npz archive ({type(exc).__name__}: {exc})")
    except Exception as exc:  # BadZipFile, EOFError, zlib.error, OSError, KeyError, ...
        fail(path, "<file>", f"not a readable .npz archive ({type(exc).__name__}: {exc})")
    stored = arrays.pop(CHECKSUM_KEY, None)
    if stored is None:
        if checksum:
            fail(path, CHECKSUM_KEY, "no checksum stored")
    elif stored.shape != () or stored.dtype.kind != "U" or str(stored) != array_sha256(arrays):
        fail(path, CHECKSUM_KEY, "the checksum does not match the arrays")
    return arrays


def save_checked_arrays(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` atomically as a flat checked file (module docstring); returns the path.

    Parameters
    ----------
    path : path-like
    arrays : mapping of str to array_like
        Numeric, boolean or string arrays (no object arrays).

    Notes
    -----
    Layout: :data:`MAGIC`; the header's byte length as ``<u8``; the UTF-8 JSON header
    ``{"arrays": [[name, dtype, shape, offset, nbytes, crc32], ...]}`` (``crc32``: the array's
    :func:`array_crc32`); zero padding to a multiple of 64 bytes; then each array's C-order
    bytes at its ``offset`` from there.
    """
    payload = {str(k): np.asarray(v, order="C") for k, v in arrays.items()}  # copied if needed
    table, offset = [], 0
    for name, a in payload.items():
        if a.dtype.hasobject:
            fail(None, name, "object arrays cannot be stored (they would need pickle)")
        table.append([name, a.dtype.str, list(a.shape), offset, a.nbytes, array_crc32({name: a})])
        offset += -(-a.nbytes // _ALIGN) * _ALIGN
    header = json.dumps({"arrays": table}).encode()
    start = -(-(len(MAGIC) + 8 + len(header)) // _ALIGN) * _ALIGN

    def write(fh):
        fh.write(MAGIC + len(header).to_bytes(8, "little") + header)
        fh.write(bytes(start - len(MAGIC) - 8 - len(header)))
        for a in payload.values():
            fh.write(a.data)
            fh.write(bytes(-(-a.nbytes // _ALIGN) * _ALIGN - a.nbytes))

    return atomic_write(path, write)


#: Bytes :func:`load_checked_arrays` reads first: the header of a cache entry, and more.
_HEAD = 4096


def load_checked_arrays(path: str | os.PathLike, skip: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """The arrays of a :func:`save_checked_arrays` file, each one's checksum verified.

    Parameters
    ----------
    path : path-like
    skip : iterable of str
        Names of arrays not to read (their bytes are neither read nor checked). Default: read
        every array, in one read.

    Returns
    -------
    dict of str to ndarray
        Writable arrays, in the file's order.

    Raises
    ------
    ConfigError
        ``<path>: <file>: not a readable array file (...)`` for a missing, empty, truncated or
        malformed file, ``<path>: crc32: ...`` when an array read does not match its checksum.
    """
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            skip = frozenset(skip)
            buf = bytearray(min(size, _HEAD) if skip else size)
            got = fh.readinto(buf)
            if got != len(buf) or buf[: len(MAGIC)] != MAGIC:
                raise ValueError("no shbmm array-file header")
            n = int.from_bytes(buf[len(MAGIC) : len(MAGIC) + 8], "little")
            if len(MAGIC) + 8 + n > len(buf):  # a long header: read the rest of it
                buf += fh.read(len(MAGIC) + 8 + n - len(buf))
            doc = json.loads(bytes(buf[len(MAGIC) + 8 : len(MAGIC) + 8 + n]))
            start = -(-(len(MAGIC) + 8 + n) // _ALIGN) * _ALIGN
            arrays, crcs = {}, {}
            for name, dtype, shape, offset, nbytes, crc in doc["arrays"]:
                if name in skip:
                    continue
                dt = np.dtype(dtype)
                if dt.hasobject or offset < 0 or start + offset + nbytes > size:
                    raise ValueError(f"array {name!r} lies outside the file or holds objects")
                if not skip:  # one buffer, read once
                    data, at = buf, start + offset
                else:
                    data, at = bytearray(nbytes), 0
                    fh.seek(start + offset)
                    if fh.readinto(data) != nbytes:
                        raise ValueError(f"array {name!r} is truncated")
                arrays[name] = np.frombuffer(
                    data, dt, count=nbytes // max(dt.itemsize, 1), offset=at
                ).reshape(shape)
                crcs[name] = crc
    except Exception as exc:  # OSError, JSON, bad header fields, reshape, ...
        fail(path, "<file>", f"not a readable array file ({type(exc).__name__}: {exc})")
    for name, a in arrays.items():
        if crcs[name] != array_crc32({name: a}):
            fail(path, "crc32", f"the checksum of {name!r} does not match its bytes")
    return arrays


def check_arrays(
    source: str | os.PathLike,
    arrays: Mapping[str, np.ndarray],
    spec: Mapping[str, tuple[str, tuple | None]],
    *,
    finite: Iterable[str] = (),
    no_inf: Iterable[str] = (),
) -> None:
    """Check the arrays read from a file against what the file must hold.

    Parameters
    ----------
    source : path-like
        The file, named by every error.
    arrays : mapping of str to ndarray
    spec : mapping of str to (str, tuple or None)
        Every key the file holds (no more, no fewer) -> (dtype name, or ``"U"`` for any
        string; shape, or None for any 1-D array).
    finite, no_inf : iterable of str
        Keys that must be finite everywhere / may hold NaN but no infinity.

    Raises
    ------
    ConfigError
        ``<source>: <key>: <problem>`` for the first problem (``<file>`` for missing or extra
        keys).
    """
    missing, extra = sorted(set(spec) - set(arrays)), sorted(set(arrays) - set(spec))
    if missing or extra:
        fail(
            source,
            "<file>",
            f"expected the keys {sorted(spec)}, missing {missing}, unexpected {extra}",
        )
    for key, (dtype, shape) in spec.items():
        a = arrays[key]
        if a.dtype.kind != "U" if dtype == "U" else a.dtype != np.dtype(dtype):
            fail(source, key, f"expected dtype {dtype}, got {a.dtype}")
        if a.shape != shape if shape is not None else a.ndim != 1:
            fail(source, key, f"expected shape {shape or '(k,)'}, got {a.shape}")
    for key in finite:
        if not np.isfinite(arrays[key]).all():
            fail(source, key, "contains NaN or infinite values")
    for key in no_inf:
        if np.isinf(arrays[key]).any():
            fail(source, key, "contains infinite values")


def remove_stale_temporaries(
    folder: str | os.PathLike, *, older_than: float = STALE_SECONDS
) -> list[Path]:
    """Delete the temporary files :func:`atomic_write` left under ``folder`` (``.<name>.*.tmp``,
    any depth) that are older than ``older_than`` seconds; returns the paths removed.

    A killed process leaves its temporary file (not the destination); a fresh one may be a
    write in progress, so only old ones go.
    """
    now = time.time()
    removed = []
    for p in Path(folder).rglob(".*.tmp"):
        with contextlib.suppress(OSError):  # gone already (another process), or not ours
            if p.is_file() and now - p.lstat().st_mtime > older_than:
                p.unlink()
                removed.append(p)
    return removed


#: Environment variable: the most seconds :func:`file_lock` waits for a lock (default
#: :data:`LOCK_TIMEOUT`).
LOCK_TIMEOUT_ENV = "SHBMM_LOCK_TIMEOUT"

#: Default wait for a lock, in seconds: far longer than any holder keeps one (a model build, a
#: batch of fits), so only a lock held by a hung process (or over NFS, a lost one) times out.
LOCK_TIMEOUT = 600.0


def lock_timeout() -> float:
    """Seconds :func:`file_lock` waits: ``$SHBMM_LOCK_TIMEOUT`` or :data:`LOCK_TIMEOUT`."""
    text = os.environ.get(LOCK_TIMEOUT_ENV)
    if text is None or not text.strip():
        return LOCK_TIMEOUT
    try:
        value = float(text)
    except ValueError:
        value = text
    return check_float(None, LOCK_TIMEOUT_ENV, value, low=0, low_open=True)


@contextlib.contextmanager
def file_lock(path: str | os.PathLike, *, timeout: float | None = None) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``path`` (created, with its folder) for the block.

    ``flock``: the kernel drops the lock when the holder exits, also when it is killed, so a
    crashed process never leaves a lock behind. Without ``fcntl`` (Windows), or where the lock
    file cannot be created, this locks nothing. A lock never hangs a run: the file is opened
    without blocking and must be a regular file (a FIFO put in its place is refused, one line),
    and the lock is waited for at most ``timeout`` seconds (default :func:`lock_timeout`), then
    ``TimeoutError`` names the file and what to do.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    path = Path(path)
    wait = lock_timeout() if timeout is None else timeout
    try:  # flock needs no write access: a lock others created is usable read-only
        path.parent.mkdir(parents=True, exist_ok=True)
        # O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer, forever
        fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_NONBLOCK, 0o666)
    except OSError:  # a folder this user may not write: nothing to lock, writes fail anyway
        yield
        return
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            fail(path, "lock", "not a regular file (a FIFO or device in its place): remove it")
        deadline, pause = time.monotonic() + wait, 0.01
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise TimeoutError(
                        f"{path}: lock: held by another process for over {wait:g} s; if no "
                        f"other shbmm run uses this cache, remove the file ({LOCK_TIMEOUT_ENV} "
                        "sets the wait)"
                    ) from None
                time.sleep(min(pause, max(0.0, deadline - time.monotonic())))
                pause = min(2 * pause, 0.5)
        yield
    finally:
        os.close(fd)  # closing releases the lock


class EntryStore:
    """Checked cache entries: ``<root>/<kind>/<key[:2]>/<key>.arrays`` for 64-hex-digit keys.

    An entry is a :func:`save_checked_arrays` file whose ``meta`` array holds the JSON
    ``{"format": format, "key": key}``, so a file that is not this store's entry of its key,
    or of another layout, is refused like a damaged one. Reading never raises for a bad file.

    Parameters
    ----------
    root : path-like
        The cache folder.
    kind : str
        Sub-folder (a name) of this store.
    format : int
        Version of the entries' layout.
    check : callable, optional
        ``check(path, arrays, skipped)`` raises ValueError for an entry that lacks something
        (keys, dtypes, shapes, values) but the arrays of ``skipped`` (a frozenset: those a
        partial read left out); ``meta`` is checked here.
    """

    _KEY = re.compile(r"[0-9a-f]{64}")

    def __init__(
        self,
        root: str | os.PathLike,
        kind: str,
        format: int,
        check: Callable[[Path, dict, frozenset], None] | None = None,
    ):
        self.root, self.kind, self.format, self.check = Path(root), kind, int(format), check

    def path(self, key: str) -> Path:
        """The file of ``key`` (ConfigError for anything but 64 hex digits)."""
        if not isinstance(key, str) or not self._KEY.fullmatch(key):
            fail(None, "key", f"expected 64 hex digits, got {key!r}")
        return self.root / self.kind / key[:2] / f"{key}.arrays"

    def _meta(self, key: str) -> np.ndarray:
        return np.array(json.dumps({"format": self.format, "key": key}))

    def verify(self, path: Path, key: str, arrays: dict, skipped=frozenset()) -> None:
        """Raise ValueError ``<path>: <key>: <problem>`` unless ``arrays`` is a good entry
        (but for the arrays of ``skipped``, not read)."""
        meta = arrays.get("meta")
        if meta is None or meta.shape != () or str(meta) != str(self._meta(key)):
            fail(path, "meta", f"expected format {self.format} and this file's key")
        if self.check is not None:
            self.check(path, arrays, frozenset(skipped))

    def read(
        self, key: str, *, remove: bool = False, skip: Iterable[str] = ()
    ) -> tuple[dict | None, str | None]:
        """``(arrays or None, problem or None)``: the checked entry of ``key`` without the
        arrays of ``skip`` (not read), None when absent or damaged; a damaged one is deleted
        when ``remove``."""
        path = self.path(key)
        if not path.is_file():
            return None, None
        skip = frozenset(skip) - {"meta"}
        try:
            arrays = load_checked_arrays(path, skip)
            self.verify(path, key, arrays, skip)
        except ValueError as exc:
            if remove:
                with contextlib.suppress(OSError):  # a read-only cache: the rewrite will fail
                    path.unlink()
            return None, str(exc)
        return arrays, None

    def write(self, key: str, arrays: Mapping[str, np.ndarray]) -> bool:
        """Store ``arrays`` (atomically) unless they fail the check; returns whether stored.

        Call it holding :meth:`lock` of the key: then no other process is writing this entry,
        and the temporary files of an earlier, killed writer of it are removed too.
        """
        path, payload = self.path(key), {**arrays, "meta": self._meta(key)}
        try:
            self.verify(path, key, payload)
        except ValueError:  # would not read back: not stored (the caller keeps its result)
            return False
        # not deflated: deflating costs more than the fit, and reading back takes longer
        save_checked_arrays(path, payload)
        head = f".{path.name}."  # its temporaries, .<name>.*.tmp (not Path.glob: slow per call)
        with os.scandir(path.parent) as found:
            for e in [e for e in found if e.name.startswith(head) and e.name.endswith(".tmp")]:
                Path(e.path).unlink(missing_ok=True)
        return True

    def lock(self, keys: Iterable[str]):
        """:func:`file_lock` shared by the writers of ``keys`` (one of 256 files in
        ``<root>/locks``), held while computing what no concurrent process should repeat."""
        stripe = hashlib.sha256("".join(keys).encode()).hexdigest()[:2]
        return file_lock(self.root / "locks" / f"{self.kind}-{stripe}.lock")

    def clean(self) -> list[Path]:
        """:func:`remove_stale_temporaries` of this store's folder."""
        folder = self.root / self.kind
        return remove_stale_temporaries(folder) if folder.is_dir() else []
