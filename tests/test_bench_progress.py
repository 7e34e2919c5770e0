"""benchmarks.progress: plain stage lines off a terminal, a tqdm bar on one; the runs that use it."""

from __future__ import annotations

import io
import re

import pytest

from benchmarks import quality, run
from benchmarks.progress import Progress, track


class Terminal(io.StringIO):
    """A stream that says it is a terminal, as stderr does in an interactive shell."""

    def isatty(self) -> bool:
        return True


def test_plain_lines_start_tenths_and_end() -> None:
    buf = io.StringIO()
    assert list(track(range(20), "demo", unit="items", stream=buf)) == list(range(20))
    lines = buf.getvalue().splitlines()
    assert lines[0] == "demo: 20 items"
    assert re.fullmatch(r"demo: 20 items done in \d+\.\d s", lines[-1]), lines[-1]
    ticks = lines[1:-1]
    # One line per further tenth, none at 100 % (the end line says it).
    assert [t.split()[1] for t in ticks] == [f"{k}/20" for k in range(2, 20, 2)]
    assert all(re.fullmatch(r"demo: \d+/20 items \(\d+ %\), [\d.]+ s, about [\d.]+ s left", t)
               for t in ticks), ticks


def test_plain_lines_one_per_big_step_and_stopped_on_error() -> None:
    buf = io.StringIO()
    with pytest.raises(RuntimeError), Progress("stage", 1000, "runs", stream=buf) as p:
        p.update(450)  # crosses four tenths at once: one line
        raise RuntimeError("boom")
    lines = buf.getvalue().splitlines()
    assert lines[0] == "stage: 1000 runs"
    assert lines[1].startswith("stage: 450/1000 runs (45 %), ")
    assert re.fullmatch(r"stage: stopped at 450/1000 runs after [\d.]+ s", lines[2]), lines[2]
    assert len(lines) == 3


def test_track_needs_a_total_without_len() -> None:
    with pytest.raises(TypeError):
        list(track(iter([1, 2]), "x", stream=io.StringIO()))
    buf = io.StringIO()
    assert list(track(iter([1, 2]), "x", total=2, stream=buf)) == [1, 2]
    assert buf.getvalue().splitlines()[-1].startswith("x: 2 items done in ")


def test_terminal_gets_a_bar_not_lines() -> None:
    term = Terminal()
    out = io.StringIO()
    with Progress("bar", 5, "runs", stream=term) as p:
        for _ in range(5):
            p.update()
        p.write("| a result row |", file=out)
    shown = term.getvalue()
    assert "bar:" in shown and "5/5 runs" in shown
    assert "done in" not in shown  # the plain end line is for logs only
    assert out.getvalue() == "| a result row |\n"


def test_run_tasks_keeps_the_given_order(capsys: pytest.CaptureFixture[str]) -> None:
    # layered-0 (8 UAVs) costs more than crossing-0 (2), so run_tasks flies it first; about 2 s.
    tasks = [("crossing", 0, 16, "default"), ("layered", 0, 16, "default")]
    assert quality._cost(tasks[1]) > quality._cost(tasks[0])
    recs = quality.run_tasks(tasks, workers=1)
    assert [(r["family"], r["seed"], r["variant"]) for r in recs] == [(f, s, v) for f, s, _, v in tasks]
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "quality: 2 scenario runs"
    assert err[-1].startswith("quality: 2 scenario runs done in ")


def test_unknown_variant_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert run.main(["--variants", "nosuch", "--out", "/nonexistent-never-written"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("unknown variants: nosuch; expected some of ")
    for v in quality.all_variants():
        assert v in err[0]
    assert "Traceback" not in err[0]
