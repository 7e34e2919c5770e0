"""Tracks and reports of a fixed sample of benchmark scenarios, dumped to and compared with a file.

A refactor must leave them equal: every report leaf and integer array exactly, float arrays to
within FLOAT_TOLERANCE (NaN equal to NaN). The tolerance is for the last bits that another numpy
build or CPU's vector paths give a sum (1e-13 m seen in tracks.pos), not for a change of rule:
a rule change moves a track by metres.
Run: ``python -m benchmarks.golden dump benchmarks/golden.npz`` (write) or
``python -m benchmarks.golden check benchmarks/golden.npz`` (compare; non-zero on a difference).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.quality import STEP_S
from benchmarks.scenarios import make
from companion.config import PlannerConfig
from companion.simulate import apply_variant, simulate_scenario

# (family, seed, variant): one of each kind of field (open, obstacles, polygons, fence, traffic,
# layers) with the variants that take different code paths; small enough for the test tier.
SAMPLE: tuple[tuple[str, int, str], ...] = (
    ("crossing", 0, "default"),
    ("head-on", 1, "default"),
    ("crossing", 0, "classic"),
    ("head-on", 1, "classic"),
    ("circle", 0, "default"),
    ("crossing", 0, "no-guide"),
    ("crossing", 0, "symmetric"),
    ("pocket", 0, "no-escape"),
    ("head-on", 1, "paper"),
    ("pocket", 0, "default"),
    ("polygons", 0, "default"),
    ("fenced", 0, "default"),
    ("traffic", 0, "default"),
    ("traffic", 0, "classic"),
    ("layered", 0, "default"),
)
CIRCLE_MAX_N = 16
FLOAT_TOLERANCE = 1e-9  # absolute, in the arrays' units (m, s, m/s)


def _leaves(prefix: str, obj: Any) -> Iterator[tuple[str, np.ndarray[Any, Any]]]:
    """Every number, string and None of a report as a named array (None as NaN, marked)."""
    if isinstance(obj, dict):
        for k in sorted(obj):
            yield from _leaves(f"{prefix}.{k}", obj[k])
    elif isinstance(obj, (list, tuple)) and obj and isinstance(obj[0], (dict, list, tuple)):
        for i, v in enumerate(obj):
            yield from _leaves(f"{prefix}[{i}]", v)
    elif obj is None:
        yield f"{prefix}:none", np.array(np.nan)
    else:
        yield prefix, np.asarray(obj)


def sample() -> dict[str, np.ndarray[Any, Any]]:
    """The sample's tracks (every array of Tracks) and reports (every leaf), keyed by name."""
    out: dict[str, np.ndarray[Any, Any]] = {}
    for family, seed, variant in SAMPLE:
        case = make(family, seed, circle_max_n=CIRCLE_MAX_N)
        res = simulate_scenario(case.scenario, apply_variant(PlannerConfig(), variant),
                                case.time_limit_s, STEP_S)
        key = f"{family}-{seed}-{variant}"
        tr = res.tracks
        for name in ("t", "pos", "ids", "starts", "goals", "traffic", "traffic_icao"):
            arr = getattr(tr, name)
            if arr is not None:
                out[f"{key}/tracks.{name}"] = np.asarray(arr)
        out[f"{key}/yielded"] = res.yielded
        out[f"{key}/escaped"] = res.escaped
        out.update((f"{key}/{k}", v) for k, v in _leaves("report", res.report))
    return out


def differences(want: dict[str, np.ndarray[Any, Any]],
                got: dict[str, np.ndarray[Any, Any]]) -> list[str]:
    """The names whose arrays are missing, extra or unequal (floats within FLOAT_TOLERANCE)."""
    bad = [f"missing: {k}" for k in sorted(want.keys() - got.keys())]
    bad += [f"extra: {k}" for k in sorted(got.keys() - want.keys())]
    for k in sorted(want.keys() & got.keys()):
        a, b = want[k], got[k]
        nan_ok = a.dtype.kind in "fc" and b.dtype.kind in "fc"
        if nan_ok:
            same = a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=FLOAT_TOLERANCE,
                                                      equal_nan=True)
        else:
            same = a.shape == b.shape and np.array_equal(a, b)
        if not same:
            bad.append(f"differs: {k}")
    return bad


def load(path: Path) -> dict[str, np.ndarray[Any, Any]]:
    """The arrays of a dump."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def main(argv: list[str] | None = None) -> int:
    """``dump PATH`` writes the sample; ``check PATH`` compares and prints each difference."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.golden", description=__doc__)
    p.add_argument("action", choices=("dump", "check"))
    p.add_argument("path", type=Path)
    args = p.parse_args(argv)
    got = sample()
    if args.action == "dump":
        np.savez_compressed(args.path, **got)  # type: ignore[arg-type]
        print(f"wrote {len(got)} arrays of {len(SAMPLE)} scenarios to {args.path}")
        return 0
    bad = differences(load(args.path), got)
    for line in bad:
        print(line)
    print(f"{len(got)} arrays of {len(SAMPLE)} scenarios: "
          f"{'equal' if not bad else f'{len(bad)} differ'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
