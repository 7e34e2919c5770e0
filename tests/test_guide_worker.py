"""The global guide off the control loop: GuideJob in a worker thread gives update_guide's routes."""

from __future__ import annotations

import dataclasses
import logging
import threading
import time

import numpy as np
import pytest

from benchmarks.scenarios import make
from companion.config import PlannerConfig
from companion.geometry.guide import GuideJob, GuideResult
from companion.guideworker import InlineGuideRunner, ThreadGuideRunner
from companion.planner import FleetInput, Obstacles, Planner

POLL_TIMEOUT_S = 20.0


def _pocket() -> tuple[Planner, FleetInput]:
    sc = make("pocket", 0).scenario
    planner = Planner(PlannerConfig(), sc.obstacles, sc.shapes)
    fleet = FleetInput(sc.ids, sc.starts, np.zeros_like(sc.starts), sc.goals, np.zeros(sc.ids.size))
    return planner, fleet


def _wait(runner: ThreadGuideRunner) -> GuideResult:
    deadline = time.monotonic() + POLL_TIMEOUT_S
    while time.monotonic() < deadline:
        res = runner.poll()
        if res is not None:
            return res
        time.sleep(0.01)
    raise AssertionError("the guide's worker never finished")


def test_split_path_plans_the_routes_update_guide_plans() -> None:
    inline, fleet = _pocket()
    inline.step(fleet, 0.1)
    want = dict(inline.update_guide(max_routes=100))
    assert want  # the pocket blocks every straight line
    split, _ = _pocket()
    split.step(fleet, 0.1)
    runner = ThreadGuideRunner()
    try:
        first = split.guide_job(max_routes=100)
        assert first is not None and first.inputs is not None and not first.vids.size
        runner.submit(first)
        assert split.apply_guide(_wait(runner)) == []  # the Guide itself: no route yet
        job = split.guide_job(max_routes=100)
        assert job is not None and job.guide is not None
        runner.submit(job)
        assert runner.busy
        got = dict(split.apply_guide(_wait(runner)))
        assert not runner.busy
    finally:
        runner.close()
    split.advance_routes()
    assert sorted(got) == sorted(want)
    for vid, route in want.items():
        np.testing.assert_allclose(got[vid], route)
        np.testing.assert_allclose(split.route_of(vid), inline.route_of(vid))
    assert split.guide_job() is None  # cached: nothing asked for


def test_the_job_runs_in_the_worker_thread() -> None:
    seen: list[str] = []
    planner, fleet = _pocket()
    planner.step(fleet, 0.1)
    job = planner.guide_job()
    assert job is not None

    class Spy(GuideJob):
        def run(self) -> GuideResult:
            seen.append(threading.current_thread().name)
            return super().run()

    runner = ThreadGuideRunner()
    try:
        runner.submit(Spy(**{f.name: getattr(job, f.name) for f in dataclasses.fields(job)}))
        _wait(runner)
    finally:
        runner.close()
    assert seen and seen[0].startswith("guide") and seen[0] != threading.current_thread().name


def test_a_result_for_old_geometry_or_an_old_goal_is_dropped() -> None:
    planner, fleet = _pocket()
    planner.step(fleet, 0.1)
    runner = InlineGuideRunner()
    first = planner.guide_job()
    assert first is not None
    runner.submit(first)
    res = runner.poll()
    assert res is not None
    planner.reconfigure(planner.cfg, planner.obstacles, planner.shapes)  # SIGHUP: new generation
    assert planner.apply_guide(res) == []
    assert planner.guide_job() is not None and planner.routes_held == 0
    # A goal moved while its route was being planned: the route is dropped and asked for again.
    planner, fleet = _pocket()
    planner.step(fleet, 0.1)
    job = planner.guide_job()
    assert job is not None
    runner.submit(job)
    built = runner.poll()
    assert built is not None
    planner.apply_guide(built)
    job = planner.guide_job(max_routes=100)
    assert job is not None
    runner.submit(job)
    routed = runner.poll()
    assert routed is not None
    moved = dataclasses.replace(fleet, goals=fleet.goals + np.array([0.0, 30.0, 0.0]))
    planner.step(moved, 0.1)
    assert planner.apply_guide(routed) == []
    again = planner.guide_job(max_routes=100)
    assert again is not None and sorted(again.vids.tolist()) == sorted(fleet.ids.tolist())


def test_a_failing_job_is_one_log_line_and_no_result(caplog: pytest.LogCaptureFixture) -> None:
    bad = GuideJob(0, None, None, np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2)))
    runner = InlineGuideRunner()
    with caplog.at_level(logging.WARNING, logger="companion.guide"):
        runner.submit(bad)
    assert runner.poll() is None and not runner.busy
    assert len(caplog.records) == 1 and "job failed" in caplog.records[0].getMessage()


def test_no_geometry_no_job() -> None:
    planner = Planner(PlannerConfig(), Obstacles.none())
    planner.step(FleetInput(np.array([1]), np.zeros((1, 3)), np.zeros((1, 3)),
                            np.array([[100.0, 0.0, 0.0]]), np.zeros(1)), 0.1)
    assert planner.guide_job() is None


def test_bench_guide_runs_both_modes_and_plans_routes() -> None:
    from benchmarks import bench_guide

    for threaded in (False, True):
        r = bench_guide.run(100, 60, threaded)
        assert r["first_route_tick"] >= 0 and int(r["routes_held"]) > 0
        assert float(r["tick_max_ms"]) >= float(r["tick_median_ms"]) > 0.0
