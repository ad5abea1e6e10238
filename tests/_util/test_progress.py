"""The progress line (shbmm._util.progress): periodic log lines, silent when quiet."""

import numpy as np


def test_progress_lines_are_periodic(capsys, monkeypatch):
    import logging

    from shbmm._util import progress
    from shbmm._util.progress import Progress
    from shbmm.cli._common import configure_logging

    clock = iter(np.arange(0.0, 1000.0, 4.0))  # 4 s per item
    monkeypatch.setattr(progress.time, "perf_counter", lambda: float(next(clock)))
    configure_logging()
    p = Progress(10, "images", interval=10)
    for done in range(1, 11):
        p(done)
    lines = capsys.readouterr().err.splitlines()
    # a line once 10 s have passed since the last (at 12, 24, 36 s), and the end (40 s)
    assert [ln.split()[1] for ln in lines] == ["3/10", "6/10", "9/10", "10/10"]
    assert lines[0] == "images: 3/10 12s eta 28s"
    short = Progress(2, "images", interval=1e9)  # a job shorter than the interval: silent
    short(1), short(2)
    assert capsys.readouterr().err == ""
    configure_logging(quiet=True)
    Progress(2, "images", interval=0)(2)
    assert capsys.readouterr().err == ""
    configure_logging(verbose=True)
    assert logging.getLogger("shbmm").isEnabledFor(logging.DEBUG)
    configure_logging()
