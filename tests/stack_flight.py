"""Whole-stack flights of scenario files: ``fly_scenario`` flies one from the ground on free
loopback ports (tests.harness.Stack) and judges the stub's truth log.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import Config, load_config
from companion.demo import free_udp_ports, stack_config, tracks_from_truth
from companion.report import compute_report
from companion.scenario import scenario_of
from tests.harness import Stack

EXIT_GRACE_S = 30.0  # a flight's daemon exits (exit_when_arrived) within its duration + this


@dataclass(frozen=True)
class Flown:
    """A finished flight: its config, the report on the truth log, and where the logs are."""

    cfg: Config
    report: dict[str, Any]
    flight_log: Path
    stub_log: str


def fly_scenario(src: Path, tmp: Path) -> Flown:
    """Fly scenario file ``src`` from the ground on the stack; judge the truth log (shapes too)."""
    cfg = load_config(src)
    run_cfg = tmp / src.name
    run_cfg.write_text(stack_config(src.read_text(), free_udp_ports(len(cfg.vehicles)),
                                    tmp / "flight.jsonl"))
    with Stack(tmp, run_cfg) as stack:
        stack.start_stub(len(cfg.vehicles))
        stack.run_daemon(cfg.sim.duration_s + EXIT_GRACE_S)
    sc = scenario_of(cfg)
    rep = compute_report(tracks_from_truth(stack.read_truth(), sc), cfg.planner,
                         sc.obstacles, shapes=sc.shapes)
    return Flown(cfg, rep, tmp / "flight.jsonl", stack.stub_log.read_text())
