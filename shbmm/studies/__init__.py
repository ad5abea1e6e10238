"""Studies built on :func:`shbmm.pipeline.evaluate`.

One experiment end to end (run), stress sweeps (stability, stability_report), model size
against accuracy and ``[model] auto`` (modelorder, modelorder_report), world size (worldsize)
the error budget (budget) and the landmark detector against the truth (detection). A new study
is one module here.
"""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "modelorder",
        "modelorder_report",
        "runs",
        "stability",
        "stability_report",
        "worldsize",
        "budget",
        "detection",
    ],
)
