"""Behaviour kept: the benchmark sample's tracks and reports equal the stored dump, array by array."""

from __future__ import annotations

from pathlib import Path

from benchmarks import golden

DUMP = Path(golden.__file__).with_name("golden.npz")


def test_sample_equals_the_stored_dump() -> None:
    """Every track and report array of benchmarks.golden.SAMPLE equals the dump (floats to 1e-9).

    A change meant to alter flight re-dumps it: ``python -m benchmarks.golden dump
    benchmarks/golden.npz``, and says so in its commit.
    """
    want = golden.load(DUMP)
    got = golden.sample()
    assert len(got) > 500
    assert golden.differences(want, got) == []


def test_a_changed_array_is_reported() -> None:
    """The comparison can fail: a track moved by a micrometre and a missing key are both named."""
    want = golden.load(DUMP)
    got = dict(want)
    key = next(k for k in got if k.endswith("tracks.pos"))
    got[key] = got[key].copy()
    got[key].flat[0] = float(got[key].flat[0]) + 1e-6
    del got[next(iter(got))]
    bad = golden.differences(want, got)
    assert f"differs: {key}" in bad
    assert any(b.startswith("missing: ") for b in bad)


def test_last_bits_of_a_float_are_not_a_difference() -> None:
    """Another numpy build's rounding (1e-13 m) is equal; an integer array must match exactly."""
    want = golden.load(DUMP)
    got = dict(want)
    key = next(k for k in got if k.endswith("tracks.pos"))
    got[key] = got[key] + 1e-13
    ids = next(k for k in got if k.endswith("tracks.ids"))
    got[ids] = got[ids] + 1
    assert golden.differences(want, got) == [f"differs: {ids}"]
