"""Stage clocks (shbmm.pipeline.stages): the arithmetic of the stage table."""

import time

import pytest

from shbmm.pipeline.stages import PARALLEL, STAGES, StageClock, stage_table


def test_parallel_stages_share_the_parallel_wall_time_by_worker_time():
    clock = StageClock()
    clock.merge(
        {"seconds": {"render": 1.0, "fit": 3.0}, "counts": {"render": 4, "fit": 4}, "peak_mb": 10.0}
    )
    clock.merge(
        {
            "seconds": {"fit": 4.0, "de-light": 1.0, "store": 1.0},
            "counts": {"fit": 6, "de-light": 10},
            "peak_mb": 30.0,
        }
    )
    clock.parallel_wall = 5.0  # two workers, 10 worker-seconds in 5 s
    clock.add("distances", 2.0, 3)
    wall = clock.wall()
    assert wall == pytest.approx(
        {"render": 0.5, "fit": 3.5, "de-light": 0.5, "store": 0.5, "distances": 2.0}
    )
    assert sum(wall[k] for k in PARALLEL) == pytest.approx(clock.parallel_wall)
    doc = clock.document()
    assert doc["counts"]["fit"] == 10 and doc["worker_peak_rss_mb"] == 30.0
    assert doc["worker_s"] == {"render": 1.0, "fit": 7.0, "de-light": 1.0, "store": 1.0}
    assert list(doc["wall_s"]) == [k for k in STAGES if k in wall]  # pipeline order


def test_stage_blocks_add_up_and_record_memory():
    clock = StageClock()
    for _ in range(2):
        with clock.stage("metrics", 5):
            time.sleep(0.01)
    assert clock.seconds["metrics"] >= 0.02 and clock.counts["metrics"] == 10
    assert clock.peak_mb["metrics"] > 10  # MB of this Python process
    with pytest.raises(ValueError, match=r"^stage: expected one of \['model'"):
        clock.add("rendering", 1.0)


def test_stage_table_rows_shares_and_rest():
    clock = StageClock()
    clock.add("model", 1.0, 1)
    clock.add("distances", 2.0, 4)
    clock.peak_mb = {"model": 100.0, "distances": 250.0}
    rows = stage_table(clock.document(), total=4.0)
    assert [r[0] for r in rows] == ["model", "distances", "(other)", "total"]
    assert rows[1] == ["distances", "2.00", "50.0 %", "2 recognizers/s", "250"]
    assert rows[2][1:3] == ["1.00", "25.0 %"]  # the time no stage accounts for


def test_tick_adds_a_workers_seconds_and_counts():
    from shbmm.pipeline.stages import tick

    clock = {"seconds": {}, "counts": {}}
    start = time.perf_counter() - 0.5
    tick(clock, "fit", start, 3)
    tick(clock, "fit", time.perf_counter(), 2)
    assert clock["counts"] == {"fit": 5} and 0.5 <= clock["seconds"]["fit"] < 5.0
    merged = StageClock()
    merged.merge({**clock, "peak_mb": 1.0})
    assert merged.counts["fit"] == 5 and merged.seconds["fit"] == clock["seconds"]["fit"]


def test_a_long_stage_says_it_is_running_and_how_long_it_took(monkeypatch, caplog):
    """Issue 28 §6: a cold run was silent for its last minute (metrics, report); now a stage
    past ANNOUNCE_S seconds says so once and its seconds at the end; a short one says nothing."""
    import logging
    import time

    from shbmm.pipeline import stages

    monkeypatch.setattr(stages, "ANNOUNCE_S", 0.05)
    clock = stages.StageClock()
    with caplog.at_level(logging.INFO, logger="shbmm"):
        with clock.stage("metrics"):
            time.sleep(0.3)
        with clock.stage("report"):
            pass
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0] == "metrics: running ..." and lines[1].startswith("metrics: done in ")
    assert not [m for m in lines if m.startswith("report")]
