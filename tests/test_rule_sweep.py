"""benchmarks.rule_sweep runs and prints one row per setting (the figures of docs/tuning.md)."""

from __future__ import annotations

import pytest

from benchmarks import rule_sweep


def test_lookahead_sweep_prints_a_row_per_setting(capsys: pytest.CaptureFixture[str]) -> None:
    assert rule_sweep.main(["--rule", "lookahead", "--seeds", "1", "--workers", "1"]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| lookahead")]
    assert [r.split("|")[1].strip() for r in rows] == [
        f"lookahead {t:g} s" for t in rule_sweep.LOOKAHEAD_S]

