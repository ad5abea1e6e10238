"""Seeding: every random draw in shbmm comes from a generator that is a function of names only.

So a draw never depends on what else is drawn, in which order, or by how many workers, and the
same files and seeds give the same tables on any machine.

- :func:`named_rng` is the rule: the generator of ``names`` is seeded from the SHA-256 of
  ``'/'.join(names)``. Image noise (:func:`image_seed`), multi-light draws, random galleries
  and the truth checks' landmark noise and light mixtures all use it.
- :func:`identity_rngs` gives the independent streams that draw one synthetic identity from its
  integer name ``(namespace, seed)``: numpy's ``SeedSequence([namespace, seed]).spawn(n)``. It
  is a function of names too; it keeps this older derivation because every face, and so every
  published table of this project, was drawn with it.

Public functions that draw take a ``seed`` (int) or a ``numpy.random.Generator`` and pass it to
``numpy.random.default_rng``; they never seed from the clock.
"""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["identity_rngs", "image_seed", "named_rng"]


def named_rng(*names) -> np.random.Generator:
    """A generator seeded from names only.

    Parameters
    ----------
    *names : str or int
        Joined with ``'/'`` (``named_rng("gallery", 0, 3, "side")`` is the generator of
        ``"gallery/0/3/side"``); a name may not contain ``'/'`` itself.

    Returns
    -------
    numpy.random.Generator
        Seeded from the first 128 bits of the SHA-256 of the joined names.
    """
    if not names:
        raise ValueError("names: expected at least one name to seed from")
    for i, name in enumerate(map(str, names)):
        if "/" in name:  # the separator: ("a/b",) and ("a", "b") would share a generator
            raise ValueError(f"names[{i}]: expected a name without '/', got {name!r}")
    key = hashlib.sha256("/".join(map(str, names)).encode()).digest()
    return np.random.default_rng(np.frombuffer(key[:16], dtype=np.uint32))


def image_seed(seed: int, pose: str, illumination: str, noise_seed: int = 0) -> np.random.Generator:
    """Sensor-noise generator of one synthetic image, from its names only."""
    return named_rng(seed, pose, illumination, noise_seed)


def identity_rngs(namespace: int, seed: int, n: int) -> list[np.random.Generator]:
    """``n`` independent generators of the synthetic identity ``(namespace, seed)``.

    Returns
    -------
    list of numpy.random.Generator
        ``default_rng`` of each child of ``SeedSequence([namespace, seed]).spawn(n)``.
    """
    root = np.random.SeedSequence([int(namespace), int(seed)])
    return [np.random.default_rng(s) for s in root.spawn(int(n))]
