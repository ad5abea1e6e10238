"""Settings of the image fit (:func:`shbmm.fitting.fit.fit_image`): one frozen dataclass that
checks its fields when made."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

from shbmm._util.validation import (
    check_bool,
    check_fields,
    check_float,
    check_int,
    fail,
)

__all__ = ["LANDMARK_REFERENCE_SCALE", "MAX_ITER", "FitSettings"]

#: Most iterations of the ℓ / β alternation a fit may be given (``max_iter``): far beyond any
#: fit that converges (a hard one takes a few dozen), so a larger value is a typing error.
MAX_ITER = 10_000

#: Face scale (px/mm) at which ``landmark_sigma`` is in pixels by default: the synthetic rigs'
#: (:attr:`shbmm.scene.rigs.Rig.scale`, 128-pixel images; the face's landmark RMS radius is
#: then about 38 px), so that the fits of the rigs' images weigh landmarks as before the SD
#: became relative to the face's size.
LANDMARK_REFERENCE_SCALE = 0.58


@dataclass(frozen=True)
class FitSettings:
    """Settings of :func:`fit_image` (all keyword; defaults are the project's).

    Parameters
    ----------
    order : {0, 1, 2}
        SH order used (at most the model's).
    n_beta, n_alpha : int or None
        β and α components used (default all of the model's).
    noise_share : float
        SD of what the model cannot explain (the MAP likelihood's noise) as a share of the median
        sample. It is much larger than sensor noise because unmodelled texture and shape errors
        are spatially correlated; with ``prior_weight`` it sets how strongly β is pulled toward
        the mean face, and so how little β can absorb shading or shadows. Being relative, it
        keeps the fit equivariant: twice the image gives twice ℓ and the same β.
    prior_weight : float
        Multiplies the prior precision ``1/σ_b²`` (0 gives plain least squares).
    gauge : bool
        Hold the reconstruction's mean albedo at the mean face's (removes the scale ambiguity).
    max_iter : int
        Most iterations of the ℓ / β alternation (1 to :data:`MAX_ITER`); a fit that has not
        met ``xi_image`` or ``xi_beta`` by then ends ``converged = False`` with the reason
        ``no convergence in <max_iter> iterations``.
    xi_image, xi_beta : float
        Stopping thresholds ξ_I (relative change of the residual norm) and ξ_β (‖δβ‖ relative to
        the prior scale ‖σ_b‖).
    shadow_k, highlight_k : float
        Thresholds, in robust residual SDs, below / above which a sample is a cast shadow /
        highlight and leaves the solves.
    floor : float
        The thresholds never come closer to zero than this many levels.
    shadow_ratio : float
        A sample darker than this share of the model's prediction is a cast shadow whatever its
        absolute residual (a shadow takes a light away; in dim regions that is few levels).
    reweight_iter : int
        The thresholds are re-applied after each of the first ``reweight_iter`` iterations, then
        the sample set is frozen so that the iteration converges.
    dark_level, saturation_level : float
        Samples at or below / at or above these levels never enter the solves.
    min_cos : float
        Vertices whose camera-frame normal makes cos < ``min_cos`` with the view axis are not
        sampled (grazing silhouettes).
    landmark_sigma : float
        Landmark noise SD for the shape prior of stage 1, in pixels of a face at
        ``landmark_reference_scale`` (the SD used grows with the face: :meth:`sigma_px`).
    landmark_reference_scale : float or None
        Scale (px/mm) at which ``landmark_sigma`` is in pixels (default
        :data:`LANDMARK_REFERENCE_SCALE`, the rigs'). Relative to the face's size, the same
        photograph at twice the resolution gives the same pose, shape and light; None keeps
        ``landmark_sigma`` in image pixels whatever the face's size (the former behaviour).

    Raises
    ------
    ValueError
        ``<field>: <problem>`` for a field of the wrong type (booleans are not numbers) or out of
        range: ``noise_share, shadow_k, highlight_k, landmark_sigma,
        landmark_reference_scale > 0``; ``prior_weight, xi_*,
        floor >= 0``; ``n_beta >= 1``; ``max_iter`` from 1 to :data:`MAX_ITER`; ``n_alpha,
        reweight_iter >= 0``; ``shadow_ratio`` in [0, 1], ``min_cos`` in [-1, 1];
        ``dark_level < saturation_level``, all finite. Integer values of float fields are stored
        as floats.
    """

    order: int = 2
    n_beta: int | None = None
    n_alpha: int | None = None
    noise_share: float = 0.3
    prior_weight: float = 1.0
    gauge: bool = True
    max_iter: int = 30
    xi_image: float = 1e-4
    xi_beta: float = 1e-4
    shadow_k: float = 3.0
    highlight_k: float = 3.0
    floor: float = 6.0
    reweight_iter: int = 4
    shadow_ratio: float = 0.6
    dark_level: float = 1.0
    saturation_level: float = 254.5
    min_cos: float = 0.2
    landmark_sigma: float = 1.0
    landmark_reference_scale: float | None = LANDMARK_REFERENCE_SCALE

    def __post_init__(self):
        """Check every field's type and range (ValueError ``<field>: <problem>``)."""
        positive = partial(check_float, low=0, low_open=True)
        non_negative, count = partial(check_float, low=0), partial(check_int, low=0)
        check_fields(
            self,
            {
                "order": partial(check_int, low=0, high=2),
                "n_beta": partial(check_int, low=1, none=True),
                "n_alpha": partial(count, none=True),
                "noise_share": positive,
                "prior_weight": non_negative,
                "gauge": check_bool,
                "max_iter": partial(check_int, low=1, high=MAX_ITER),
                "xi_image": non_negative,
                "xi_beta": non_negative,
                "shadow_k": positive,
                "highlight_k": positive,
                "floor": non_negative,
                "reweight_iter": count,
                "shadow_ratio": partial(check_float, low=0, high=1),
                "dark_level": check_float,
                "saturation_level": check_float,
                "min_cos": partial(check_float, low=-1, high=1),
                "landmark_sigma": positive,
                "landmark_reference_scale": partial(positive, none=True),
            },
        )
        if self.saturation_level <= self.dark_level:
            fail(
                None,
                "saturation_level",
                f"expected more than dark_level={self.dark_level}, got {self.saturation_level}",
            )

    def sigma_px(self, scale: float) -> float:
        """The landmark SD (pixels) for a face of ``scale`` px/mm: ``landmark_sigma`` scaled by
        ``scale / landmark_reference_scale`` (unscaled when that is None), since landmark errors
        grow with the face's size in pixels."""
        if self.landmark_reference_scale is None:
            return self.landmark_sigma
        return self.landmark_sigma * float(scale) / self.landmark_reference_scale
