"""60-second soak: 20 stub vehicles flying legs; no growth in memory or descriptors."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest

from benchmarks.soak import run_soak

pytestmark = pytest.mark.integration
WARMUP_S = 16.0  # imports, take-offs and the first allocations settle
RSS_TOLERANCE_KB = 3 * 1024


def test_soak_no_growth_in_memory_or_descriptors(tmp_path: Path) -> None:
    samples = run_soak(20, 60.0, tmp_path)
    steady = [s for s in samples if s.t_s >= WARMUP_S]
    assert len(steady) >= 15
    third = len(steady) // 3
    first, last = steady[:third], steady[-third:]
    rss0 = statistics.median(s.rss_kb for s in first)
    rss1 = statistics.median(s.rss_kb for s in last)
    assert rss1 - rss0 < RSS_TOLERANCE_KB + 0.03 * rss0, (rss0, rss1)
    assert statistics.median(s.fds for s in last) <= statistics.median(s.fds for s in first)
    assert max(s.tick_p50_ms for s in steady) < 50.0  # half the 100 ms period, on a busy box
    assert steady[-1].ticks > 400
