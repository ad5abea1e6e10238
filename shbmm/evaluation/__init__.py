"""Evaluation: protocol files (protocol) to image tables and gallery/probe splits (splitting),
experiment files (experiment), the runner (fits cached, in parallel; run_experiment), per-probe
results and results.json (results), metrics, reports and the regression gate (gate)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "experiment": ["Experiment", "load_experiment"],
        "fitcache": [
            "CODE",
            "ENTRY_FORMAT",
            "code_versions",
            "fit_key",
            "fit_store",
            "lookup",
            "recipe",
            "recipe_key",
        ],
        "gate": ["EXIT", "GateError", "check_results", "make_baseline"],
        "metrics": [
            "accuracy_table",
            "bootstrap_ci",
            "clustered_ci",
            "cmc",
            "count_table",
            "evaluate",
            "mcnemar",
            "rank1",
            "subject_distances",
            "true_rank",
            "validate",
        ],
        "protocol": ["MultiLight", "Protocol", "load_protocol", "parse_protocol"],
        "report": ["PAPER_TABLE1", "cell_table", "markdown_table", "mcnemar_table", "write_tables"],
        "results": ["REFERENCE_METRIC", "recognise", "summarise"],
        "runner": ["Features", "compute_features", "run_experiment", "work_items"],
        "schema": ["RESULTS_SCHEMA_PATH", "results_schema"],
        "splitting": ["Split", "image_table", "splits"],
    },
)
