"""Evaluation: protocol files (protocol) to image tables and gallery/probe splits (splitting),
experiment files (experiment), the runner (fits cached, in parallel; run_experiment), per-probe
results and results.json (results), metrics, reports and the regression gate (gate); data sets
on disk (sources, diskrun) and Dask clusters (cluster); the similarity scores kept with a run
(scores) and their verification metrics (verification), the export to bob.bio.base (bob) and
the notebook API (api: run, load_run); oracle fits (oraclefit) and the error budget (budget)."""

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
        "metrics",
        "oraclefit",
        "protocol",
        "report",
        "report_figures",
        "results",
        "runner",
        "schema",
        "scores",
        "sources",
        "splitting",
        "stages",
        "verification",
        "world",
        "worldsize",
    ],
)
