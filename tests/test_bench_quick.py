"""The quick benchmark's code path on a few scenarios per family: JSON fields, Markdown agreement."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest

from benchmarks import orca, run
from benchmarks.scenarios import FAMILIES, make
from companion.geometry.shapes import ShapeIndex

NEW_FAMILIES = ("pocket", "polygons", "fenced", "crowded")

PER_FAMILY = 2  # the first seeds of each family of the quick run: well under a minute on 2 cores
REQUIRED = ("success_rate", "danger_entries", "median_path_ratio", "energy")


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str]:
    """Run the quick benchmark (capped per family, small speed sizes) once for the module."""
    out = tmp_path_factory.mktemp("bench")
    rc = run.main(["--quick", "--per-family", str(PER_FAMILY), "--sizes", "10,100", "--ticks", "5",
                   "--out", str(out), "--workers", "2"])
    assert rc == 0
    res = json.loads((out / "bench-results.json").read_text(encoding="utf-8"))
    md = (out / "bench-results.md").read_text(encoding="utf-8")
    for png in ("quality_by_family.png", "separation_hist.png", "tick_time.png"):
        assert (out / png).stat().st_size > 1000
    return res, md


def _table_rows(md: str, heading: str) -> dict[str, list[str]]:
    """Rows of the first table under ``heading``, keyed by their first cell."""
    section = md.split(heading, 1)[1]
    table: list[list[str]] = []
    for line in section.splitlines():
        if not line.startswith("|"):
            if table:
                break
            continue
        table.append([c.strip() for c in line.strip("|").split("|")])
    # table[0] is the header, table[1] the |---| separator.
    return {cells[0]: cells[1:] for cells in table[2:]}


def _num(cell: str) -> float | None:
    return None if cell == "-" else float(cell)


def test_json_has_required_fields(results: tuple[dict[str, Any], str]) -> None:
    res, _ = results
    assert set(res["planner_tick_ms"]) == {"10", "100"}
    assert set(res["orca_step_ms"]) == {"10", "100"}
    assert all(v > 0 for v in res["planner_tick_ms"].values())
    for variant in ("default", "no-guide", "symmetric", "no-escape", "paper"):
        entry = res["quality"][variant]
        assert entry["scenarios"] == PER_FAMILY * len(FAMILIES)
        for key in REQUIRED:
            assert isinstance(entry[key], int | float), (variant, key)
    assert res["mavlink"]["pymavlink_decode_msgs_per_s"] > 0
    assert res["mavlink"]["pymavlink_encode_msgs_per_s"] > 0


def test_orca_figures_when_installed(results: tuple[dict[str, Any], str]) -> None:
    res, _ = results
    if orca.available():
        assert "orca" in res["quality"]
        assert all(v is not None and v > 0 for v in res["orca_step_ms"].values())
        for key in REQUIRED:
            assert isinstance(res["quality"]["orca"][key], int | float)
    else:
        # Without the optional extra the APF variants still run and ORCA is reported as null.
        assert "orca" not in res["quality"]
        assert all(v is None for v in res["orca_step_ms"].values())


def test_markdown_matches_json(results: tuple[dict[str, Any], str]) -> None:
    res, md = results
    half = 5e-4 + 1e-9  # a 3-decimal cell is within half its last digit (0.2395 prints 0.239)
    rows = _table_rows(md, "## Quality, all families")
    assert set(rows) == set(res["variants"])
    keys = ["scenarios"] + [k for k, _ in run.QUALITY_COLUMNS]
    for variant, cells in rows.items():
        for key, cell in zip(keys, cells, strict=True):
            want = res["quality"][variant][key]
            got = _num(cell)
            if want is None:
                assert got is None
            else:
                assert got == pytest.approx(want, abs=half), (variant, key)
    speed = _table_rows(md, "## Speed")
    for n, ms in res["planner_tick_ms"].items():
        assert _num(speed[n][0]) == pytest.approx(ms, abs=half)
        assert _num(speed[n][1]) == (None if res["orca_step_ms"][n] is None
                                     else pytest.approx(res["orca_step_ms"][n], abs=half))


def test_per_family_tables_for_every_variant(results: tuple[dict[str, Any], str]) -> None:
    res, md = results
    half = 5e-4 + 1e-9
    section = md.split("## Quality per family", 1)[1]
    for key, title in run.FAMILY_TABLES:
        rows = _table_rows(section, f"**{title}**")
        assert set(rows) == set(FAMILIES), title
        for f, cells in rows.items():
            for v, cell in zip(res["variants"], cells, strict=False):
                want = res["quality"][v]["by_family"].get(f, {}).get(key)
                got = _num(cell)
                assert got == (None if want is None else pytest.approx(want, abs=half)), (title, f, v)
    assert [k for k, _ in run.FAMILY_TABLES][-1] == "median_time_to_goal_s"


def test_default_has_no_danger_entries_on_pairs(results: tuple[dict[str, Any], str]) -> None:
    res, _ = results
    fam = res["quality"]["default"]["by_family"]
    assert fam["crossing"]["danger_entries"] == 0
    assert fam["head-on"]["danger_entries"] == 0


def test_default_has_no_danger_entries_anywhere(results: tuple[dict[str, Any], str]) -> None:
    res, _ = results
    assert res["quality"]["default"]["danger_entries"] == 0


def test_failures_are_reproducible_from_family_and_seed(results: tuple[dict[str, Any], str]) -> None:
    res, _ = results
    for fl in res["quality"]["default"]["failures"]:
        case = make(fl["family"], fl["seed"], circle_max_n=fl["circle_max_n"])
        assert case.spec.n == fl["n"]
        assert case.spec.m == fl["m"]


def test_generator_keeps_starts_and_goals_clear() -> None:
    for seed in range(5):
        sc = make("dense", seed).scenario
        for pts in (sc.starts[:, :2], sc.goals[:, :2]):
            for c, r in zip(sc.obstacles.centers, sc.obstacles.radii, strict=True):
                assert (((pts - c) ** 2).sum(axis=1) ** 0.5 - r > 50.0).all()
            d = ((pts[:, None] - pts[None]) ** 2).sum(axis=2) ** 0.5
            assert d[~(d == 0)].min() >= 50.0
    assert re.fullmatch(r"dense-\d+", make("dense", 3).spec.name)


def test_scenarios_are_deterministic() -> None:
    a, b = make("circle", 4).scenario, make("circle", 4).scenario
    assert (a.starts == b.starts).all()


def test_new_families_default_all_arrive_safely(results: tuple[dict[str, Any], str]) -> None:
    res, md = results
    fam = res["quality"]["default"]["by_family"]
    for f in NEW_FAMILIES:
        assert fam[f]["scenarios"] == PER_FAMILY
        assert fam[f]["success_rate"] == 1.0, f
        assert fam[f]["danger_entries"] == 0, f
        assert f"| {f} |" in md
    # Without the guide the pockets trap the UAVs (the local minimum the guide is for).
    assert res["quality"]["no-guide"]["by_family"]["pocket"]["success_rate"] < 1.0
    assert set(res["guide_update"]) == {"100"}
    assert res["guide_update"]["100"]["routes_held"] >= 0


def test_geometry_generators_keep_starts_and_goals_clear() -> None:
    for fam in ("polygons", "fenced"):
        for seed in range(4):
            sc = make(fam, seed).scenario
            index = ShapeIndex(sc.shapes)
            for pts in (sc.starts[:, :2], sc.goals[:, :2]):
                assert (index.min_clearance(pts) > 50.0).all(), (fam, seed)
    sc = make("pocket", 3).scenario
    assert sc.shapes.polygons and sc.obstacles.m == 0  # odd seeds: one U polygon
    assert make("pocket", 2).scenario.obstacles.m > 5  # even seeds: a chain of disks
    g = make("crowded", 1).scenario.goals[:, :2]
    d = ((g[:, None] - g[None]) ** 2).sum(axis=2) ** 0.5
    assert d[d > 0].min() >= 40.0 - 1e-9
