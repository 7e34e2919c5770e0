"""benchmarks.rule_sweep runs and prints one row per setting (the figures of docs/tuning.md)."""

from __future__ import annotations

import pytest

from benchmarks import rule_sweep


def test_lookahead_sweep_prints_a_row_per_setting(capsys: pytest.CaptureFixture[str]) -> None:
    assert rule_sweep.main(["--rule", "lookahead", "--seeds", "1", "--workers", "1"]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| lookahead")]
    assert [r.split("|")[1].strip() for r in rows] == [
        f"lookahead {t:g} s" for t in rule_sweep.LOOKAHEAD_S]


@pytest.mark.parametrize(("rule", "settings"), [("traffic_exit", rule_sweep.EXIT_ROWS),
                                                ("settling_band", rule_sweep.SETTLING_ROWS),
                                                ("goal_give_way", rule_sweep.GOAL_GIVE_WAY_ROWS)])
def test_a_sweep_that_picks_a_default_shows_the_seeds_it_was_not_tuned_on(
    rule: str, settings: tuple[tuple[str, dict[str, object]], ...],
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert rule_sweep.main(["--rule", rule, "--seeds", "1", "--workers", "1"]) == 0
    rows = [ln.split("|") for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ")]
    labels = [r[1].strip() for r in rows[1:]]
    tuned = [label for label, _ in settings]
    assert labels == tuned + [f"{label} (held out, {k0}-{k0})" for k0 in rule_sweep.HELD_OUT_FIRST_SEEDS
                              for label in tuned]
    # Every row flew its scenario: a median path ratio of at least 1 (the straight line).
    assert all(float(r[6]) >= 0.99 for r in rows[1:])
