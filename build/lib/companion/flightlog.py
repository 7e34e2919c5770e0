"""Flight log writer and reader (JSON Lines, schema in docs/flight-log.md)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

SCHEMA_VERSION = 1
FLUSH_INTERVAL_S = 0.5  # at most this much is lost to a SIGKILL
DECIMALS = 4  # floats are written to 0.1 mm, 0.1 mrad

_V3 = "[%.4f,%.4f,%.4f]"
# One vehicle of a step record, keys in the order of docs/flight-log.md ("cmd": null variant).
_ROW = ('{"sysid":%d,"id":%d,"pos":' + _V3 + ',"vel":' + _V3 + ',"cmd":' + _V3 + ',"f_a":' + _V3
        + ',"f_u":' + _V3 + ',"f_o":' + _V3 + ',"yield":%s,"escape":%s,"arrived":%s,'
        '"state":"%s","travelled":%.4f}')
_ROW_NO_CMD = _ROW.replace('"cmd":' + _V3, '"cmd":null')
_JSON_BOOL = ("false", "true")


def _clean(x: Any) -> Any:
    """JSON-safe: numpy to Python, non-finite floats to null, floats to mm/mrad precision."""
    if isinstance(x, np.ndarray):
        return [_clean(v) for v in x.tolist()]
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        f = float(x)
        return round(f, DECIMALS) if math.isfinite(f) else None
    return x


class FlightLog:
    """Append-only JSON Lines log; flushed every FLUSH_INTERVAL_S of log time and on close."""

    def __init__(self, path: str | Path, *, append: bool = False) -> None:
        self.path = Path(path)
        mode = "a" if append else "w"
        self._f: IO[str] = open(self.path, mode, encoding="utf-8")  # noqa: SIM115 - owned handle
        self._last_flush = -math.inf

    def write(self, record: dict[str, Any], t: float) -> None:
        """Append one record (``t`` seconds since start is stored in it)."""
        rec = {"type": record.get("type", "event"), "t": round(t, DECIMALS)}
        rec.update(_clean(record))
        self._f.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self._flush_due(t)

    def write_step(self, t: float, sysids: list[int], ids: list[int], floats: np.ndarray[Any, Any],
                   sent: list[bool], flags: list[tuple[bool, bool, bool]],
                   states: list[str]) -> None:
        """Append a step record; ``floats`` (N, 19): pos, vel, cmd, f_a, f_u, f_o, travelled.

        The same line ``write`` makes of the equivalent dict, formatted in one pass (one record
        with every vehicle per tick is the daemon's hot path); non-finite rows take ``write``'s
        way so they become nulls.
        """
        if not np.isfinite(floats).all():
            rows = []
            for k, f in enumerate(floats.tolist()):
                rows.append({
                    "sysid": sysids[k], "id": ids[k], "pos": f[0:3], "vel": f[3:6],
                    "cmd": f[6:9] if sent[k] else None, "f_a": f[9:12], "f_u": f[12:15],
                    "f_o": f[15:18], "yield": flags[k][0], "escape": flags[k][1],
                    "arrived": flags[k][2], "state": states[k], "travelled": f[18]})
            self.write({"type": "step", "vehicles": rows}, t)
            return
        b = _JSON_BOOL
        parts = []
        for k, f in enumerate(floats.tolist()):
            y, e, a = flags[k]
            if sent[k]:
                parts.append(_ROW % (sysids[k], ids[k], *f[:18], b[y], b[e], b[a], states[k],
                                     f[18]))
            else:
                parts.append(_ROW_NO_CMD % (sysids[k], ids[k], *f[0:6], *f[9:18], b[y], b[e],
                                            b[a], states[k], f[18]))
        self._f.write(f'{{"type":"step","t":{json.dumps(round(t, DECIMALS))},"vehicles":['
                      + ",".join(parts) + "]}\n")
        self._flush_due(t)

    def _flush_due(self, t: float) -> None:
        """Flush if FLUSH_INTERVAL_S has passed since the last flush (SIGKILL loses no more)."""
        if t - self._last_flush >= FLUSH_INTERVAL_S:
            self.flush()
            self._last_flush = t

    def flush(self) -> None:
        """Push buffered lines to the OS."""
        self._f.flush()

    def close(self) -> None:
        """Flush, fsync and close."""
        if self._f.closed:
            return
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_flight_log(path: str | Path) -> Iterator[dict[str, Any]]:
    """Yield the records of a flight log; a torn last line (killed writer) is skipped."""
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict):
                yield rec
