"""Evaluation: protocol files to splits (protocol), experiment files (experiment), the runner (fits
cached, in parallel), metrics, reports, results.json and the regression gate (gate)."""

from shbmm._util.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "experiment": ["Experiment", "load_experiment", "run_experiment"],
        "gate": ["check_results", "make_baseline"],
        "metrics": [
            "accuracy_table",
            "bootstrap_ci",
            "cmc",
            "count_table",
            "evaluate",
            "mcnemar",
            "rank1",
            "subject_distances",
            "true_rank",
            "validate",
        ],
        "protocol": [
            "MultiLight",
            "Protocol",
            "Split",
            "image_table",
            "load_protocol",
            "parse_protocol",
            "splits",
        ],
        "report": ["PAPER_TABLE1", "cell_table", "markdown_table", "mcnemar_table", "write_tables"],
        "runner": ["Features", "compute_features", "fit_key", "work_items"],
    },
)
