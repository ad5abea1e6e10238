"""The experiment's model: built or imported once into the cache, loaded once per process.

A synthetic ``[model]`` is built from the scene's exemplar faces
(:func:`shbmm.model.cached_model_path`); one with ``bfm`` from faces sampled from a Basel Face
Model (:func:`shbmm.data.bfm.cached_bfm_model_path`). Workers load the file themselves
(:func:`shared_model`), so a model is never pickled to a worker.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from shbmm.model import SHBMM, cached_model_path, load_model

__all__ = ["model_file", "shared_model"]


@lru_cache(maxsize=2)
def shared_model(path: str | os.PathLike) -> SHBMM:
    """The model stored at ``path``, loaded (and checked) once per process and path."""
    return load_model(str(path))


def model_file(cache: str | os.PathLike, model: dict, *, workers: int = 1) -> Path:
    """The cached model file of an experiment's ``[model]`` (build_model keywords, or ``bfm``).

    Parameters
    ----------
    cache : path-like
        The cache folder.
    model : dict
        :attr:`shbmm.experiment.config.Experiment.model`.
    workers : int
        Processes that make a new synthetic model's exemplar faces (the model is the same for
        any number).
    """
    if "bfm" in model:
        from shbmm.data.bfm import cached_bfm_model_path  # scipy.io and h5py only when needed

        return cached_bfm_model_path(cache, **model)
    return cached_model_path(cache, workers=workers, **model)
