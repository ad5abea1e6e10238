"""Provenance: which machine, which code and which cache folder a result comes from."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

import numpy as np

__all__ = ["cache_root", "git_revision", "machine"]


def machine() -> str:
    """One line naming this machine: CPU, cores, Python, numpy and its BLAS."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        from threadpoolctl import threadpool_info

        blas = ",".join(sorted({f"{i['internal_api']} {i['version']}" for i in threadpool_info()}))
    except Exception:  # pragma: no cover - threadpoolctl comes with scikit-learn
        blas = "unknown BLAS"
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__} ({blas})"
    )


def git_revision() -> str:
    """Short commit hash of the checkout the package runs from, or ``"unknown"``."""
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cache_root(cache: str | os.PathLike | None = None) -> Path:
    """The cache folder of models and fits: ``cache``, else ``$SHBMM_CACHE``, else
    ``~/.cache/shbmm``."""
    return Path(cache or os.environ.get("SHBMM_CACHE") or Path.home() / ".cache" / "shbmm")
