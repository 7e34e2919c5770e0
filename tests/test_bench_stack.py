"""Integration tier: the stack and codec benchmarks run end to end and print their figures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_stack_flies_a_small_fleet_and_prints_its_figures() -> None:
    r = subprocess.run([sys.executable, "benchmarks/bench_stack.py", "--vehicles", "4",
                        "--seconds", "2"], check=False, cwd=ROOT, capture_output=True, text=True,
                       timeout=150)
    assert r.returncode == 0, r.stderr[-2000:]
    header, row = r.stdout.strip().splitlines()[-2:]
    assert header.split()[:3] == ["N", "tick", "Hz"]
    cells = row.split()
    assert cells[0] == "4"
    assert 9.0 <= float(cells[1]) <= 10.5  # ticks per second at the 10 Hz default
    # Every flying vehicle got a setpoint each tick: about 4 x 10 a second.
    assert 30 <= float(cells[7]) <= 42
    assert float(cells[2].removesuffix("ms")) > 0.0


def test_bench_codec_prints_a_figure_for_every_codec_path() -> None:
    r = subprocess.run([sys.executable, "-m", "benchmarks.bench_codec", "--frames", "50",
                        "--repeat", "1"], check=False, cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    figures = {line.rsplit(None, 1)[0].strip(): float(line.rsplit(None, 1)[1])
               for line in r.stdout.splitlines() if line.startswith("  ")}
    assert len(figures) == 7 and all(us > 0.0 for us in figures.values())
    assert "ours, batch of 50, signed" in figures


def test_bench_stack_attach_feeds_a_viewer_and_a_scraper() -> None:
    r = subprocess.run([sys.executable, "benchmarks/bench_stack.py", "--vehicles", "4",
                        "--seconds", "3", "--attach"], check=False, cwd=ROOT, capture_output=True,
                       text=True, timeout=150)
    assert r.returncode == 0, r.stderr[-2000:]
    header, row = r.stdout.strip().splitlines()[-2:]
    assert header.split()[-5:] == ["map", "frames", "/", "vehicles", "scrapes"]
    cells = row.split()
    frames, vehicles, scrapes = float(cells[-4]), float(cells[-2]), float(cells[-1])
    assert frames >= 8  # 4 Hz over 3 s plus the clients' start
    assert vehicles == 4 and scrapes >= 3
    assert 9.0 <= float(cells[1]) <= 10.5
