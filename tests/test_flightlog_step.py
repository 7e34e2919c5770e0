"""Pure tier: the step record formatted in one pass is the record ``write`` makes of the dict."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from companion.flightlog import FlightLog, read_flight_log


def reference_rows(floats: np.ndarray, sent: list[bool]) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for k, f in enumerate(floats):
        rows.append({"sysid": k + 1, "id": 256 + k + 1, "pos": f[0:3], "vel": f[3:6],
                     "cmd": f[6:9] if sent[k] else None, "f_a": f[9:12], "f_u": f[12:15],
                     "f_o": f[15:18], "yield": k == 1, "escape": False, "arrived": k == 2,
                     "state": "healthy", "travelled": f[18]})
    return rows


def test_write_step_matches_write_of_the_same_record(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    floats = rng.normal(0.0, 300.0, (4, 19))
    floats[0, 3] = -0.0
    floats[3, 6:9] = 1e-7  # rounds to zero either way
    sent = [True, False, True, True]
    for bad in (False, True):
        if bad:
            floats[2, 12] = np.nan  # a row with no force: null, as write() gives it
        fast, slow = tmp_path / f"fast{bad}.jsonl", tmp_path / f"slow{bad}.jsonl"
        with FlightLog(fast) as log:
            log.write_step(1.23456, [1, 2, 3, 4], [257, 258, 259, 260], floats, sent,
                           [(k == 1, False, k == 2) for k in range(4)], ["healthy"] * 4)
        with FlightLog(slow) as log:
            log.write({"type": "step", "vehicles": reference_rows(floats, sent)}, 1.23456)
        a, b = list(read_flight_log(fast)), list(read_flight_log(slow))
        assert len(a) == 1 and a[0]["t"] == 1.2346
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
        assert list(a[0]["vehicles"][0]) == list(b[0]["vehicles"][0])  # key order too
