"""The paper's figures as checks (apf-spec.md, last section), flown by `companion simulate`."""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from companion.config import load_config
from companion.plot import tracks_from_log
from companion.simulate import run_simulation

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "config" / "scenarios"


@cache
def report(name: str, variant: str = "default") -> dict[str, Any]:
    return run_simulation(load_config(SCEN / name), variant=variant).report


def by_id(rep: dict[str, Any]) -> dict[int, dict[str, Any]]:
    return {v["id"]: v for v in rep["vehicles"]}


def test_fig4_plain_apf_fails_and_algorithm2_escapes_with_clearance() -> None:
    plain = report("fig4-local-minimum.toml", "no-escape")
    v = plain["vehicles"][0]
    assert (not v["reached_goal"]) or plain["system"]["danger_entries"] > 0
    good = report("fig4-local-minimum.toml")
    v = good["vehicles"][0]
    assert v["reached_goal"]
    assert v["min_obstacle_clearance_m"] > 0.0
    assert good["system"]["danger_entries"] == 0
    assert good["escaped"] == [1]


def test_fig5_only_the_shorter_path_uav_changes_course_and_saves_energy() -> None:
    rep = report("fig5-two-uav.toml")
    v = by_id(rep)
    cfg = load_config(SCEN / "fig5-two-uav.toml")
    # UAV 3 departs later: at the encounter it has flown less and is the one that yields.
    assert rep["yielded"] == [3]
    assert v[2]["max_cross_track_m"] < 1.0
    assert v[3]["max_cross_track_m"] > 3.0  # it changed course (it passes behind UAV 2)
    assert rep["system"]["min_separation_m"] > cfg.planner.danger_radius_m
    assert rep["system"]["all_reached"]
    sym = report("fig5-two-uav.toml", "symmetric")
    assert rep["system"]["energy"] < sym["system"]["energy"]


@pytest.mark.parametrize("name", ["fig6-multi-obstacle.toml", "head-on.toml", "circle-swap-8.toml"])
def test_all_reach_without_danger_entries(name: str) -> None:
    rep = report(name)
    assert rep["system"]["all_reached"], rep["vehicles"]
    assert rep["system"]["danger_entries"] == 0
    cfg = load_config(SCEN / name)
    if len(cfg.vehicles) > 1:
        assert rep["system"]["min_separation_m"] > cfg.planner.danger_radius_m
    if cfg.obstacles:
        assert rep["system"]["min_obstacle_clearance_m"] > 0.0


def test_report_has_the_documented_fields() -> None:
    rep = report("fig6-multi-obstacle.toml")
    for v in rep["vehicles"]:
        assert set(v) >= {"id", "reached_goal", "time_to_goal_s", "path_length_m", "turn_total_rad",
                          "max_cross_track_m", "min_separation_m", "min_obstacle_clearance_m"}
    assert set(rep["system"]) >= {"all_reached", "min_separation_m", "min_obstacle_clearance_m",
                                  "danger_entries", "path_length_m", "turn_total_rad", "energy"}
    s = rep["system"]
    assert s["path_length_m"] == pytest.approx(sum(v["path_length_m"] for v in rep["vehicles"]), abs=0.01)
    assert s["energy"] == pytest.approx(s["path_length_m"] + s["turn_total_rad"], abs=0.01)


def test_cli_json_log_and_plot(tmp_path: Path) -> None:
    log = tmp_path / "f4.jsonl"
    png = tmp_path / "f4.png"
    r = subprocess.run(
        [sys.executable, "-m", "companion", "simulate", str(SCEN / "fig4-local-minimum.toml"),
         "--json", "--log", str(log), "--plot", str(png)],
        capture_output=True, text=True, check=True,
    )
    rep = json.loads(r.stdout)
    assert rep["system"]["all_reached"] and rep["variant"] == "default"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert records[0]["type"] == "meta" and records[0]["source"] == "simulate"
    steps = [x for x in records if x["type"] == "step"]
    events = {x["event"] for x in records if x["type"] == "event"}
    assert {"escape", "arrived"} <= events
    assert set(steps[0]["vehicles"][0]) >= {"sysid", "pos", "vel", "cmd", "yield", "escape", "arrived"}
    # The log replays into the same tracks the plot command draws.
    tracks, obstacles, _, _ = tracks_from_log(log)
    assert tracks.pos.shape[1] == 1 and obstacles.m == 1
    r2 = subprocess.run([sys.executable, "-m", "companion", "plot", str(log), "-o", str(tmp_path / "p.png")],
                        capture_output=True, text=True, check=False)
    assert r2.returncode == 0, r2.stderr
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_cli_table_and_variant_paper_runs() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "companion", "simulate", str(SCEN / "head-on.toml"), "--variant", "paper"],
        capture_output=True, text=True, check=True,
    )
    assert "variant paper" in r.stdout and "danger entries" in r.stdout


def test_simulate_without_starts_is_a_clear_error(tmp_path: Path) -> None:
    f = tmp_path / "nostart.toml"
    f.write_text("[[vehicle]]\nsystem_id = 1\ngoal = { east_m = 1.0, north_m = 0.0 }\n")
    r = subprocess.run([sys.executable, "-m", "companion", "simulate", str(f)],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    assert "needs a start for every vehicle" in r.stderr
