"""Evaluation: protocol files (protocol) to image tables and gallery/probe splits (splitting),
experiment files (experiment), the runner (fits cached, in parallel; run_experiment), per-probe
results (results) and results.json (summary), metrics and their intervals, reports and the
regression gate (gate); data sets on disk (sources, diskrun) and Dask clusters (cluster); the
similarity scores kept with a run (scores) and their verification metrics (verification), the
export to bob.bio.base (bob) and the notebook API (api: run, load_run); stress sweeps
(stability, stability_report); model size against accuracy and ``[model] auto`` (modelorder,
modelorder_report); the Lee et al. 2005 layout (lee2005), time per stage (timing), the
speed-accuracy chart (speed); oracle fits (oraclefit) and the error budget (budget)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    [
        "api",
        "bob",
        "budget",
        "cluster",
        "distcache",
        "diskrun",
        "experiment",
        "featuretable",
        "fitcache",
        "gate",
        "intervals",
        "lee2005",
        "metrics",
        "modelorder",
        "modelorder_report",
        "oraclefit",
        "protocol",
        "report",
        "report_figures",
        "results",
        "runner",
        "schema",
        "scores",
        "sources",
        "speed",
        "splitting",
        "stability",
        "stability_report",
        "stages",
        "summary",
        "timing",
        "verification",
        "world",
        "worldsize",
    ],
)
