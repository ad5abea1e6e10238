"""Multi-light images as weighted sums of single-light images (Sec. 5.2 of Zhang et al. 2005).

Each single-light image of a PIE-like rig is ``I_k = A + F_k``: the room's ambient light ``A`` (the
no-flash image) plus flash ``k``. A multi-light image under flashes ``k`` with weights ``w_k`` is
``I = A + Σ w_k (I_k − A)``: ambient counted once, flashes added in linear intensity (undo any
camera gamma before combining). Weights are drawn at random and normalised to sum to 1, so the
result stays in the single-light images' range.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["combine", "draw_combinations"]


def draw_combinations(
    names: Sequence[str],
    n_images: int,
    rng: np.random.Generator,
    *,
    n_lights: tuple[int, int] = (2, 4),
    weights: tuple[float, float] = (0.2, 1.0),
) -> list[tuple[tuple[str, ...], np.ndarray]]:
    """Random light combinations: ``n_images`` pairs (light names, weights summing to 1).

    Parameters
    ----------
    names : sequence of str
        Single-light illuminations to draw from (no repeats within one image).
    n_images : int
    rng : numpy.random.Generator
    n_lights : (int, int)
        Inclusive range of lights per image.
    weights : (float, float)
        Range of the raw uniform weights before normalisation.
    """
    lo, hi = n_lights
    if not 1 <= lo <= hi <= len(names):
        raise ValueError(f"n_lights: expected 1 <= low <= high <= {len(names)}, got {n_lights}")
    if not 0 < weights[0] <= weights[1]:
        raise ValueError(f"weights: expected 0 < low <= high, got {weights}")
    out = []
    for _ in range(int(n_images)):
        k = int(rng.integers(lo, hi + 1))
        pick = rng.choice(len(names), size=k, replace=False)
        w = rng.uniform(*weights, size=k)
        out.append((tuple(names[i] for i in pick), w / w.sum()))
    return out


def combine(singles: np.ndarray, ambient: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``A + Σ w_k (I_k − A)``.

    Parameters
    ----------
    singles : (k, ...) ndarray
        Single-light images (each with ambient).
    ambient : (...) ndarray
        The ambient-only image.
    weights : (k,) ndarray

    Returns
    -------
    ndarray
        Same shape as ``ambient``, float.
    """
    s = np.asarray(singles, dtype=float)
    a = np.asarray(ambient, dtype=float)
    w = np.asarray(weights, dtype=float)
    if s.shape[1:] != a.shape or len(w) != len(s):
        raise ValueError(
            f"singles, ambient, weights: shapes {s.shape}, {a.shape}, {w.shape} do not match"
        )
    return a + np.tensordot(w, s - a, axes=1)
