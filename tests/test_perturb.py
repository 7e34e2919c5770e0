"""benchmarks.perturb flies each seed again from starts moved by a micrometre and counts the locks."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import perturb


def test_the_40_m_grid_is_the_suites_and_repeats_move_only_the_starts() -> None:
    sc, limit_s = perturb._scenario(perturb.GRID_FAMILY, 2)
    g = sc.goals[:, :2]
    gaps = np.linalg.norm(g[:, None] - g[None], axis=-1)
    # As the suite builds it: the spacing the spec records is rounded to 0.1 m.
    assert np.isclose(gaps[gaps > 0].min(), perturb.GRID_SPACING_M, rtol=1e-3)
    assert limit_s == perturb.GRID_LIMIT_S
    todo = perturb.runs(["crowded", perturb.GRID_FAMILY], 3, None, 1e-6)
    assert len(todo) == 3 * (40 + perturb.GRID_SEEDS)
    assert [r[2] for r in todo[:3]] == [0, 1, 2]
    # Held out: the 60 circle seeds after the full run's 60, once each.
    held = perturb.runs(["circle"], 1, 60, 1e-6, first_seed=60)
    assert [r[1] for r in held] == list(range(60, 120))


def test_a_run_prints_one_row_per_family_with_its_unfinished_flights(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["--families", "head-on", "--seeds", "2", "--repeats", "2", "--workers", "1"]
    assert perturb.main(argv) == 0
    rows = [ln.split() for ln in capsys.readouterr().out.splitlines() if ln.startswith("head-on")]
    assert len(rows) == 1
    fam, flights, unfinished, danger, path, _time, *bad = rows[0]
    assert (fam, flights, danger) == ("head-on", "4", "0")
    assert int(unfinished) == len(bad)
    assert float(path) >= 1.0


def test_an_unknown_family_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert perturb.main(["--families", "nowhere"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nowhere" in err
