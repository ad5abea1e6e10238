"""What one probe costs, stage by stage: the ``timing`` block of each recognizer in results.json.

Every figure is measured inside the run (:func:`shbmm.pipeline.recognition.recognise` stores them
in each per-probe row, :func:`timing_block` averages them), in milliseconds of wall time on the
run's machine (a shared machine makes them noisy; ratios between recognizers of one run are
the meaningful part):

=========================  ========================================================================
``fit_ms_per_image``       median SHBMM fit time over the run's test images (kept from schema 1's
                           first version; the same for every recognizer)
``enrol_ms_per_image``     the recognizer's ``fit`` on the gallery of all its splits, per gallery
                           image, timed in this run (NN: storing the rows; harmonic subspace: the
                           nine harmonic images of each gallery face)
``features_ms_per_probe``  a probe's features: its fit's time when the features come from the fit
                           (``fit_included``; for a fit read from the cache, the time it took when
                           computed, ``Features.fit_seconds``), plus its share of building the
                           feature matrix (whitening, de-lit rows; a learned preset also its share
                           of the world learner's transform)
``match_ms_per_pair``      computing the probe × gallery distances, per pair; for distances read
                           from the distance cache (``distances_cached``), the time of the
                           computation when it was made, stored with them
                           (:mod:`shbmm.pipeline.distcache`)
``match_ms_per_probe``     per probe: its share of the distance computation plus ranking its
                           split's distances (the cells' ``ms_per_probe``, averaged over probes)
``ms_per_probe``           ``features_ms_per_probe + match_ms_per_probe``: identifying one probe
                           against an enrolled gallery, fit included (the speed-accuracy chart's x)
=========================  ========================================================================

Not in any figure: rendering (synthetic images), building the model, learning on a world set
(:mod:`shbmm.pipeline.world`; ``provenance.stages`` has those), and the harmonic probes'
inlier masking, which happens as their rows are read and so counts as matching.
"""

from __future__ import annotations

import pandas as pd

from shbmm.recognize import RECOGNIZERS

__all__ = ["TIMING_COLUMNS", "timing_block"]

#: Per-probe columns the figures come from (besides ``ms_per_probe``).
TIMING_COLUMNS = ("features_ms", "enrol_ms_per_image", "match_ms_per_pair", "distances_cached")


def timing_block(rows: pd.DataFrame, fit_ms: float) -> dict:
    """The ``timing`` block of one recognizer.

    Parameters
    ----------
    rows : pandas.DataFrame
        Its per-probe rows (columns ``recognizer``, ``ms_per_probe`` and, in rows of this
        version, :data:`TIMING_COLUMNS`).
    fit_ms : float
        Median fit time of the run's images, ms.

    Returns
    -------
    dict
        The fields of the module docstring; only ``fit_ms_per_image`` and
        ``match_ms_per_probe`` for rows without the stage columns.
    """
    match = float(rows["ms_per_probe"].mean())
    out = {"fit_ms_per_image": float(fit_ms), "match_ms_per_probe": match}
    if not all(c in rows for c in TIMING_COLUMNS):
        return out
    feat = float(rows["features_ms"].mean())
    base = str(rows["recognizer"].iloc[0]).partition("/")[0]
    spec = RECOGNIZERS.get(base)
    return out | {
        "enrol_ms_per_image": float(rows["enrol_ms_per_image"].mean()),
        "features_ms_per_probe": feat,
        "match_ms_per_pair": float(rows["match_ms_per_pair"].mean()),
        "ms_per_probe": feat + match,
        "fit_included": bool(spec.needs_fit) if spec is not None else True,
        "distances_cached": bool(rows["distances_cached"].astype(bool).any()),
    }
