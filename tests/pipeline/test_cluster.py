"""Fits on a Dask cluster: the same numbers as a local run (skipped without dask installed)."""

import pytest
from conftest import tiny_experiment, tiny_protocol

from shbmm.pipeline.cluster import parse_scheduler


def test_scheduler_values():
    assert parse_scheduler("local:2") == ("local", 2)
    assert parse_scheduler("tcp://10.0.0.5:8786") == ("address", "tcp://10.0.0.5:8786")
    assert parse_scheduler("head:8786") == ("address", "tcp://head:8786")
    for bad in ("local:0", "local", "8786", "", "local:two"):
        with pytest.raises(ValueError, match="--scheduler: expected local:N"):
            parse_scheduler(bad)


def _sigint_blocked() -> bool:
    """Whether SIGINT is blocked in this process's main thread (``/proc``'s signal mask)."""
    import signal
    from pathlib import Path

    mask = next(
        line.split()[1]
        for line in Path("/proc/self/status").read_text().splitlines()
        if line.startswith("SigBlk:")
    )
    return bool(int(mask, 16) >> (signal.SIGINT - 1) & 1)


@pytest.mark.skipif(not hasattr(__import__("signal"), "pthread_sigmask"), reason="POSIX masks")
def test_joblib_workers_start_with_ctrl_c_blocked_and_the_callers_mask_is_restored():
    """A Ctrl-C at a terminal reaches the whole process group: a worker still importing printed
    a traceback beside ``shbmm: interrupted`` (the CLI stops the workers itself). Python's own
    resource tracker unblocked SIGINT as it started; that no longer reaches the workers."""
    import pathlib

    from shbmm.pipeline.cluster import run_items, stop_workers

    if not pathlib.Path("/proc/self/status").exists():
        pytest.skip("reads signal masks from /proc")
    stop_workers()  # fresh workers, started by this call
    try:
        blocked = list(run_items(_sigint_blocked, [()] * 4, workers=2))
    finally:
        stop_workers()
    assert blocked == [True] * 4
    assert not _sigint_blocked()  # the caller's own mask is back


#: The quick experiment's recognizers on the tiny experiment's small model.
QUICK_RECOGNIZERS = [
    "beta-nn/cosine",
    "delit-nn/correlation",
    "beta-alpha-nn/cosine",
    "raw-pixels/correlation",
]


def _same_numbers(a_dir, b_dir):
    """Every cell (accuracy, intervals, probe count) and per-probe row of two runs."""
    import json

    import pandas as pd

    keys = ("gallery", "probe", "accuracy", "ci95", "ci95_wilson", "n_probes")
    a, b = (json.loads((d / "results.json").read_text()) for d in (a_dir, b_dir))
    assert list(a["recognizers"]) == list(b["recognizers"])
    for rec in a["recognizers"]:
        cells = [[{k: c[k] for k in keys} for c in r["recognizers"][rec]["cells"]] for r in (a, b)]
        assert cells[0] == cells[1], rec
    pa, pb = (pd.read_csv(d / "per_probe.csv") for d in (a_dir, b_dir))
    cols = ["recognizer", "split", "probe", "predicted", "rank", "correct", "distance"]
    pd.testing.assert_frame_equal(pa[cols], pb[cols])
    return a, b


@pytest.mark.slow
def test_quick_protocol_on_a_local_cluster_gives_the_local_runs_numbers(tmp_path):
    """eval/quick.toml's protocol (4 subjects, 3 poses, 96 images) with a small model, once in
    this process and once on a two-worker Dask cluster (worker threads, to keep the test
    short), each from an empty fit cache: every cell, interval and per-probe row is the same."""
    pytest.importorskip("distributed")
    from pathlib import Path

    from shbmm.experiment.config import load_experiment
    from shbmm.pipeline.cluster import dask_client
    from shbmm.studies.runs import run_experiment

    protocol = Path(__file__).resolve().parents[2] / "protocols" / "quick.toml"
    (tmp_path / "q.toml").write_text(
        tiny_experiment(name="quick", protocol=protocol.as_posix(), recognizers=QUICK_RECOGNIZERS)
    )
    exp = load_experiment(tmp_path / "q.toml")
    run_experiment(exp, tmp_path / "local", cache=tmp_path / "c1")
    with dask_client("local:2", processes=False) as client:
        run_experiment(exp, tmp_path / "dask", cache=tmp_path / "c2", scheduler=client)
    a, b = _same_numbers(tmp_path / "local", tmp_path / "dask")
    assert b["provenance"]["scheduler"].startswith(("tcp://", "inproc://"))
    assert b["provenance"]["fits_cached"] == 0 and a["provenance"]["images"] == 96


@pytest.mark.slow
def test_run_scheduler_local_n_on_worker_processes(tmp_path):
    """``shbmm run --scheduler local:2``: two worker processes fit, write their fits to the
    shared cache (a rerun on it fits nothing) and give the local run's numbers."""
    pytest.importorskip("distributed")
    from shbmm.cli import main

    (tmp_path / "tiny.toml").write_text(
        tiny_protocol(
            count=2,
            poses=["frontal"],
            illuminations=["f01", "f05", "f08"],
            multilight=None,
            probes=None,
            cells=None,
        )
    )
    (tmp_path / "e.toml").write_text(tiny_experiment(recognizers=QUICK_RECOGNIZERS, paper="none"))
    run = ["run", str(tmp_path / "e.toml")]
    assert main([*run, "--out", str(tmp_path / "a"), "--cache", str(tmp_path / "c1")]) == 0
    dask = [*run, "--cache", str(tmp_path / "c2"), "--scheduler", "local:2"]
    assert main([*dask, "--out", str(tmp_path / "b")]) == 0
    _, b = _same_numbers(tmp_path / "a", tmp_path / "b")
    assert b["provenance"]["scheduler"] == "local:2" and b["provenance"]["fits_cached"] == 0
    # the workers wrote the fits to the shared cache: a local run on it fits nothing
    assert main([*run, "--out", str(tmp_path / "c"), "--cache", str(tmp_path / "c2")]) == 0
    _, c = _same_numbers(tmp_path / "a", tmp_path / "c")
    assert c["provenance"]["fits_cached"] == c["provenance"]["images"] == 6
    assert main([*run, "--out", str(tmp_path / "d"), "--scheduler", "local:0"]) == 2


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys):
    pytest.importorskip("distributed")
    from shbmm.pipeline.cluster import dask_client

    with pytest.raises(ValueError, match="--scheduler: cannot reach the scheduler at tcp://127"):
        with dask_client("127.0.0.1:1", timeout="1s"):
            pass
