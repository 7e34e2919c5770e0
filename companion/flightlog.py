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
        return round(f, 4) if math.isfinite(f) else None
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
        rec = {"type": record.get("type", "event"), "t": round(t, 4)}
        rec.update(_clean(record))
        self._f.write(json.dumps(rec, separators=(",", ":")) + "\n")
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
