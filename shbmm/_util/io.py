"""Small file helpers: atomic writes, 8-bit PNG images, image sizes from file headers, and the
check that an output path can be written before any work is done.

Errors are :class:`shbmm._util.validation.ConfigError` lines naming the path
(``big.png: image of 100000 x 100000 pixels (by its header), more than the 4096 pixels per
side read; downscale it first``).
"""

from __future__ import annotations

import contextlib
import mmap
import os
import struct
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from shbmm._util.validation import fail

__all__ = [
    "MAX_IMAGE_BYTES",
    "MAX_IMAGE_SIDE",
    "atomic_write",
    "check_image_file",
    "check_output",
    "exif_orientation",
    "image_size",
    "is_mapped",
    "keep_freed_memory",
    "no_hugepage_advice",
    "no_leak_restart",
    "read_png",
    "release",
    "scratch_array",
    "tune_worker",
    "upright",
    "write_image",
    "write_npz",
    "write_png",
]

MAX_IMAGE_SIDE = 4096
"""Largest width or height (pixels) of an image file read (:func:`read_png`); a larger one is
refused from its header, before it is decoded. ``shbmm fit`` works at the image's full
resolution (the fit's raster, the cast-shadow detection, the de-lit image and the figure),
so its memory and time grow with the image's area: 4096 is the largest size a shared machine
survives. The synthetic rigs render 128 x 128, and a face needs no more than about 1000 px:
downscale a larger photograph (and its landmarks) first."""

MAX_IMAGE_BYTES = 512 << 20
"""Largest image file (bytes) read: twice an uncompressed 4096 x 4096 four-channel float32
image. It bounds what formats whose header :func:`image_size` does not parse (JPEG 2000, EXR,
Radiance HDR, Sun raster ...) can make OpenCV decode before the size is checked."""


def atomic_write(path: str | os.PathLike, write: Callable[[object], None] | bytes | str) -> Path:
    """Write a file so that readers see either the old file or the whole new one.

    Parameters
    ----------
    path : path-like
        Destination; its folder is created.
    write : bytes, str or callable
        The content, or a function that writes it to a binary file object.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make shared reports unreadable
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(write):
                write(fh)
            else:
                fh.write(write.encode() if isinstance(write, str) else write)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def scratch_array(shape: tuple, dtype, folder: str | os.PathLike) -> np.ndarray:
    """A zeroed array backed by a nameless file in ``folder`` (a memory map), for matrices
    larger than a run should hold in memory.

    The file is unlinked at once: its space goes back when the last reference to the array
    does, also when the process is killed. Pages the process has touched count in its resident
    memory until :func:`release` gives them back to the page cache.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=folder, prefix=".scratch.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w+b") as fh:
            out = np.memmap(fh, dtype=dtype, mode="w+", shape=tuple(shape))
    finally:
        os.unlink(name)
    return out


def no_hugepage_advice() -> None:
    """Stop numpy from advising the kernel to back large arrays with huge pages, in this process.

    With transparent huge pages in ``madvise`` mode and ``defrag`` set to ``madvise``, that
    advice makes the first touch of a fresh array wait for memory compaction.
    A run allocates many such arrays (features, distance temporaries); the CLI and the runner's
    workers call this. No effect where numpy has no such switch.
    """
    # numpy 2 keeps it in numpy._core; numpy 1.x in numpy.core (its numpy._core is a stub)
    core = np._core if np.lib.NumpyVersion(np.__version__) >= "2.0.0" else np.core
    switch = getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)
    if switch is not None:
        switch(False)


def keep_freed_memory(mmap_threshold: int = 256 << 20, trim_threshold: int = 1 << 30) -> bool:
    """In a worker process: let glibc's malloc serve blocks up to ``mmap_threshold`` bytes
    from its heap and keep up to ``trim_threshold`` bytes of it when freed (``mallopt``).

    A batch fit allocates and frees arrays of 1-40 MB (the sampled basis, ``B β`` of the batch,
    the de-lighting's products); above malloc's threshold each is a fresh ``mmap`` whose every
    page faults and is zeroed on first touch, which this avoids. A worker's memory then stays
    near its largest batch's. Returns whether it was applied (not off glibc).
    """
    import ctypes
    import platform

    if platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)
    m_trim_threshold, m_mmap_threshold = -1, -3  # malloc.h
    ok = libc.mallopt(m_mmap_threshold, ctypes.c_int(mmap_threshold))
    return bool(ok and libc.mallopt(m_trim_threshold, ctypes.c_int(trim_threshold)))


def no_leak_restart(limit: int = 4 << 30) -> None:
    """In a joblib (loky) worker: let its memory grow by up to ``limit`` bytes past what it
    held after its first task before loky calls it a leak and restarts it.

    With psutil installed, loky restarts a worker whose memory grew 300 MB past that reference.
    A cold run's first task in each worker builds exemplar faces; its next ones hold the model,
    more than that, so every worker would be restarted once (a new process, its imports and the
    model read again). The threshold is a private setting of loky's; where it is absent, nothing
    changes.
    """
    from joblib.externals.loky import process_executor

    if isinstance(getattr(process_executor, "_MAX_MEMORY_LEAK_SIZE", None), int):
        process_executor._MAX_MEMORY_LEAK_SIZE = max(process_executor._MAX_MEMORY_LEAK_SIZE, limit)


@contextlib.contextmanager
def children_ignore_ctrl_c(*, loky: bool = True):
    """Start worker processes inside this block: they inherit SIGINT blocked, so a Ctrl-C at
    the terminal (sent to the whole process group) reaches this process alone, which stops
    them; a worker caught in its imports printed a traceback of its own. Threads started in
    the block (joblib's executor manager, which restarts workers) inherit the mask too; this
    thread's mask is restored after. A no-op where signal masks are not available. ``loky``:
    also start joblib's own resource tracker first (for joblib workers; not for a plain
    subprocess)."""
    import signal

    block = getattr(signal, "pthread_sigmask", None)
    if block is None:
        yield
        return
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()  # its start unblocks SIGINT (Python 3.11); started first
    if loky:  # so does loky's (joblib 1.3), started by the first worker's launch otherwise
        from joblib.externals.loky.backend import resource_tracker as loky_tracker

        loky_tracker.ensure_running()
    previous = block(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        block(signal.SIG_SETMASK, previous)


def tune_worker() -> None:
    """What a runner's worker process sets for itself: :func:`no_hugepage_advice` (as the CLI
    does), :func:`no_leak_restart` and :func:`keep_freed_memory` (each idempotent)."""
    no_hugepage_advice()
    no_leak_restart()
    keep_freed_memory()


def release(array: np.ndarray) -> None:
    """Drop the pages of a :func:`scratch_array` (or a view of it) from this process's resident
    memory (``MADV_DONTNEED``: written values stay in the page cache and the file); other
    arrays are left alone."""
    mm = _map_of(array)
    if mm is not None and hasattr(mmap, "MADV_DONTNEED"):  # not on Windows
        mm.madvise(mmap.MADV_DONTNEED)


def is_mapped(array) -> bool:
    """Whether ``array`` is, or is a view of, a memory map (``numpy.asarray`` of a
    ``numpy.memmap`` is a plain ndarray whose base is the map)."""
    return _map_of(array) is not None


def _map_of(array):
    base = array
    while base is not None and not isinstance(base, np.memmap):
        base = getattr(base, "base", None)
    return getattr(base, "_mmap", None)


def write_npz(fh, arrays: dict, *, compress: bool = False) -> None:
    """Write ``arrays`` to the binary file ``fh`` in ``numpy.savez``'s layout (one ``.npy``
    member each, zip64, stored or deflated), giving each memory map's pages back
    (:func:`release`) once it is written, so writing many mapped blocks holds one at a time."""
    import zipfile

    how = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(fh, mode="w", compression=how, allowZip64=True) as zf:
        for name, a in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(a), allow_pickle=False)
            release(a)


def check_output(path: str | os.PathLike, *, key: str = "--out", folder: bool = True) -> Path:
    """Check, before any work, that an output folder (or file) can be written.

    Parameters
    ----------
    path : path-like
    key : str
        The option or argument named in the error (``--out``).
    folder : bool
        True: ``path`` is a folder (created later if missing), so an existing file there is
        refused; False: a file to be written, so an existing folder there is refused.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        One line, ``--out: <path> is an existing file, not a folder`` or ``--out: <path> is
        not writable (...)``. Writability is tried by creating (and removing) a temporary file
        in the nearest existing folder, since permission bits do not tell for root or
        read-only mounts.
    """
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        fail(None, key, f"{path} is an existing file, not a folder")
    if not folder and path.is_dir():
        fail(None, key, f"{path} is an existing folder, not a file")
    near = path if folder else path.parent
    while not near.exists() and near != near.parent:
        near = near.parent
    if not near.is_dir():
        fail(None, key, f"{path} cannot be created: {near} is a file, not a folder")
    try:
        tempfile.TemporaryFile(dir=near).close()
    except OSError as exc:
        fail(None, key, f"{path} is not writable ({exc.strerror or exc} in {near})")
    return path


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an (H, W) or (H, W, 3) image on the 0-255 scale as an 8-bit PNG (rounded, clipped)."""
    return write_image(path, image, suffix=".png")


def write_image(
    path: str | os.PathLike, image: np.ndarray, *, suffix: str | None = None, quality: int = 95
) -> Path:
    """Write an (H, W) or (H, W, 3) image on the 0-255 scale as 8 bits (rounded, clipped) in
    the format of ``suffix`` (default the path's: ``.png``, ``.pgm``, ``.jpg`` at ``quality``)."""
    img = np.clip(np.round(np.asarray(image, dtype=float)), 0, 255).astype(np.uint8)
    suffix = (suffix or Path(path).suffix).lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if suffix in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(suffix, img, params)  # other formats take no quality (OpenCV warns)
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {img.shape}")
    return atomic_write(path, buf.tobytes())


def _jpeg_size(fh) -> tuple[int, int] | None:
    """(width, height) from a JPEG's first start-of-frame segment."""
    fh.seek(2)
    while True:
        marker = fh.read(2)
        while marker[:1] == b"\xff" and marker[1:] == b"\xff":  # fill bytes
            marker = marker[1:] + fh.read(1)
        if len(marker) < 2 or marker[0] != 0xFF:
            return None
        kind = marker[1]
        if kind in (0xD8, 0x01) or 0xD0 <= kind <= 0xD7:  # segments without a length
            continue
        head = fh.read(2)
        if len(head) < 2 or kind == 0xD9:
            return None
        length = struct.unpack(">H", head)[0]
        if 0xC0 <= kind <= 0xCF and kind not in (0xC4, 0xC8, 0xCC):
            sof = fh.read(5)
            if len(sof) < 5:
                return None
            height, width = struct.unpack(">HH", sof[1:5])
            return width, height
        fh.seek(length - 2, os.SEEK_CUR)


def _tiff_size(fh, head: bytes) -> tuple[int, int] | None:
    """(width, height) from a classic TIFF's first image file directory."""
    e = "<" if head[:2] == b"II" else ">"
    fh.seek(struct.unpack(e + "I", head[4:8])[0])
    n = fh.read(2)
    if len(n) < 2:
        return None
    size = {}
    for _ in range(min(struct.unpack(e + "H", n)[0], 4096)):
        entry = fh.read(12)
        if len(entry) < 12:
            return None
        tag, kind = struct.unpack(e + "HH", entry[:4])
        if tag in (256, 257):  # ImageWidth, ImageLength: SHORT (3) or LONG
            size[tag] = (
                struct.unpack(e + "H", entry[8:10])[0]
                if kind == 3
                else struct.unpack(e + "I", entry[8:12])[0]
            )
    return (size[256], size[257]) if len(size) == 2 else None


def _pnm_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from a PBM/PGM/PPM/PFM header (comments skipped)."""
    text = b" ".join(line.split(b"#")[0] for line in head.splitlines())
    tokens = text.split()
    try:
        return int(tokens[1]), int(tokens[2])
    except (IndexError, ValueError):
        return None


def image_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """(width, height) an image file's header claims, read without decoding the image.

    PNG, JPEG, BMP, TIFF, WebP and PBM/PGM/PPM/PFM headers are parsed; None for another format
    or a header that cannot be parsed (the caller then relies on :data:`MAX_IMAGE_BYTES`).
    """
    with open(path, "rb") as fh:
        head = fh.read(64)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            return struct.unpack(">II", head[16:24])
        if head[:2] == b"\xff\xd8":
            return _jpeg_size(fh)
        if head[:2] == b"BM" and len(head) >= 26:
            w, h = struct.unpack("<ii", head[18:26])
            return abs(w), abs(h)  # a negative height is a top-down bitmap
        if head[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_size(fh, head)
        if head[:4] == b"RIFF" and head[8:12] == b"WEBP" and len(head) >= 30:
            if head[12:16] == b"VP8X":
                w, h = int.from_bytes(head[24:27], "little"), int.from_bytes(head[27:30], "little")
                return w + 1, h + 1
            if head[12:16] == b"VP8L":
                b = int.from_bytes(head[21:25], "little")
                return (b & 0x3FFF) + 1, ((b >> 14) & 0x3FFF) + 1
            if head[12:16] == b"VP8 ":
                w, h = struct.unpack("<HH", head[26:30])
                return w & 0x3FFF, h & 0x3FFF
        if head[:1] == b"P" and head[1:2] in b"123456fF" and head[1:2]:
            return _pnm_size(head + fh.read(192))
    return None


def _check_size(path, width: int, height: int, how: str, max_side: int) -> None:
    if width < 1 or height < 1:
        fail(None, str(path), f"image of {width} x {height} pixels ({how}): empty")
    if max(width, height) > max_side:
        fail(
            None,
            str(path),
            f"image of {width} x {height} pixels ({how}), more than the "
            f"{max_side} pixels per side read; downscale it first",
        )


def check_image_file(path: str | os.PathLike, *, max_side: int = MAX_IMAGE_SIDE) -> Path:
    """Check, before decoding, that ``path`` is an image file of a size that can be read.

    Parameters
    ----------
    path : path-like
    max_side : int
        Largest width or height (default :data:`MAX_IMAGE_SIDE`).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        ``<path>: not a readable image file`` (missing, a folder, empty, larger than
        :data:`MAX_IMAGE_BYTES`), or ``<path>: image of W x H pixels (by its header), ...``.
    """
    path = Path(path)
    if not path.is_file() or path.stat().st_size == 0:
        fail(None, str(path), "not a readable image file")
    if path.stat().st_size > MAX_IMAGE_BYTES:
        fail(
            None,
            str(path),
            f"not a readable image file ({path.stat().st_size} bytes, more "
            f"than the {MAX_IMAGE_BYTES} read)",
        )
    try:
        size = image_size(path)
    except (OSError, struct.error):
        size = None
    if size is not None:
        _check_size(path, *size, "by its header", max_side)
    return path


def _decode(data: np.ndarray) -> tuple[np.ndarray | None, str]:
    """``cv2.imdecode`` with what the codecs print on file descriptor 2 (``libpng error: ...``)
    taken instead of printed: ``(image or None, their text on one line)``. OpenCV's own
    errors (``cv2.error``) are that text too, so a bad file is one line, never a traceback."""
    try:
        saved = os.dup(2)
    except OSError:  # no standard error to take over
        saved = None
    with tempfile.TemporaryFile() as said:
        if saved is not None:
            sys.stderr.flush()
            os.dup2(said.fileno(), 2)
        try:
            img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
            error = ""
        except cv2.error as exc:
            img, error = None, f"OpenCV: {str(exc).strip().splitlines()[-1]}"
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
        said.seek(0)
        text = " ".join(said.read().decode(errors="replace").split())
    return img, "; ".join(t for t in (text, error) if t)


def exif_orientation(data: bytes) -> int:
    """The EXIF orientation (1-8; 1 upright) a JPEG's bytes carry, 1 when they carry none.

    Cameras store the sensor's pixels and say in this tag how to turn them: a portrait photograph
    is usually stored sideways with orientation 6, and read as stored it is fitted sideways.
    """
    if data[:2] != b"\xff\xd8":
        return 1
    at = 2
    while at + 4 <= len(data) and data[at] == 0xFF:
        marker, size = data[at + 1], int.from_bytes(data[at + 2 : at + 4], "big")
        if marker == 0xE1 and data[at + 4 : at + 10] == b"Exif\x00\x00":
            return _tiff_orientation(data[at + 10 : at + 2 + size])
        if marker in (0xDA, 0xD9):  # image data starts: no EXIF before it
            return 1
        at += 2 + size
    return 1


def _tiff_orientation(tiff: bytes) -> int:
    """Tag 0x0112 of a TIFF header's first IFD (EXIF's layout), 1 when absent or malformed."""
    order = {b"II": "little", b"MM": "big"}.get(tiff[:2])
    if order is None or len(tiff) < 8:
        return 1
    ifd = int.from_bytes(tiff[4:8], order)
    n = int.from_bytes(tiff[ifd : ifd + 2], order) if ifd + 2 <= len(tiff) else 0
    for i in range(n):
        e = tiff[ifd + 2 + 12 * i : ifd + 14 + 12 * i]
        if len(e) == 12 and int.from_bytes(e[:2], order) == 0x0112:
            value = int.from_bytes(e[8:10], order)
            return value if 1 <= value <= 8 else 1
    return 1


def upright(image: np.ndarray, orientation: int) -> np.ndarray:
    """The image as it is to be seen: EXIF ``orientation`` (1-8) undone.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray
        As stored.

    Returns
    -------
    (H, W) or (W, H) (and C) ndarray
    """
    turn = {
        1: lambda a: a,
        2: lambda a: a[:, ::-1],  # mirrored
        3: lambda a: a[::-1, ::-1],  # upside down
        4: lambda a: a[::-1],
        5: lambda a: a.swapaxes(0, 1),  # transposed
        6: lambda a: np.rot90(a, -1),  # stored turned 90° anticlockwise: turn clockwise
        7: lambda a: a[::-1, ::-1].swapaxes(0, 1),
        8: lambda a: np.rot90(a, 1),
    }
    return np.ascontiguousarray(turn[int(orientation)](image))


def read_png(path: str | os.PathLike, *, max_side: int = MAX_IMAGE_SIDE) -> np.ndarray:
    """Read an image file as float32 grey levels (H, W); ValueError naming an unreadable file.

    A JPEG's EXIF orientation is applied (:func:`upright`): the image is returned as it is to
    be seen, not as the sensor stored it.

    The size is checked from the file's header before it is decoded
    (:func:`check_image_file`) and again after; OpenCV's and the codecs' complaints
    (``libpng error: ...``) become the one line of the file's error instead of being printed.
    """
    check_image_file(path, max_side=max_side)
    data = np.fromfile(str(path), dtype=np.uint8)
    img, said = _decode(data)
    if img is None or img.size == 0:
        fail(None, str(path), "not a readable image file" + (f" ({said})" if said else ""))
    img = upright(img, exif_orientation(data.tobytes()))
    _check_size(path, img.shape[1], img.shape[0], "decoded", max_side)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        return (img / 257.0).astype(np.float32)
    return img.astype(np.float32)
