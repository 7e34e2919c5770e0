"""Ground truth: the JSON Lines log the stub writes (``--truth-log``) and its reader."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class TruthTrack:
    """One vehicle's true state over time: t (T,) s since stub start, enu/vel (T, 3), ..."""

    vehicle_id: int  # the daemon's key for it (Config.vehicle_ids): link and system id
    sysid: int
    t: FloatArray
    enu: FloatArray
    lat: FloatArray
    lon: FloatArray
    alt: FloatArray
    vel: FloatArray
    mode: tuple[str, ...]
    armed: BoolArray

    def at(self, t_s: float) -> FloatArray:
        """ENU position (3,) linearly interpolated at ``t_s``."""
        return np.array([np.interp(t_s, self.t, self.enu[:, k]) for k in range(3)])

    def speed_h(self) -> FloatArray:
        """Horizontal speed (T,)."""
        return np.hypot(self.vel[:, 0], self.vel[:, 1])


def format_records(
    t_s: float,
    ids: list[int],
    sysids: list[int],
    enu: FloatArray,
    lat: FloatArray,
    lon: FloatArray,
    alt: FloatArray,
    vel: FloatArray,
    modes: list[str],
    armed: list[bool],
) -> str:
    """The JSON Lines text for every vehicle at one physics step (hand-formatted: hot path)."""
    parts = []
    for k, sysid in enumerate(sysids):
        e, v = enu[k], vel[k]
        parts.append(
            f'{{"t": {t_s:.3f}, "id": {ids[k]}, "sysid": {sysid}, '
            f'"enu": [{e[0]:.3f}, {e[1]:.3f}, {e[2]:.3f}], '
            f'"lat": {lat[k]:.9f}, "lon": {lon[k]:.9f}, "alt": {alt[k]:.3f}, '
            f'"vel": [{v[0]:.3f}, {v[1]:.3f}, {v[2]:.3f}], '
            f'"mode": "{modes[k]}", "armed": {"true" if armed[k] else "false"}}}\n'
        )
    return "".join(parts)


class TruthWriter:
    """Appends truth records to a file; the caller flushes (at least every second, and at exit)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f: IO[str] = self.path.open("w", encoding="utf-8")

    def write(self, text: str) -> None:
        """Write already formatted lines."""
        self._f.write(text)

    def flush(self) -> None:
        """Push buffered lines to the file."""
        self._f.flush()

    def close(self) -> None:
        """Flush and close."""
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def read_truth_log(path: str | Path) -> dict[int, TruthTrack]:
    """Read a truth log into one TruthTrack per vehicle id (a torn last line is skipped)."""
    rows: dict[int, list[dict[str, object]]] = {}
    sysids: dict[int, int] = {}
    with Path(path).open(encoding="utf-8") as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # the stub may be mid-write
            if "icao" in rec:
                continue  # a manned aircraft (read_truth_traffic)
            # Logs written before vehicle ids have no "id": their system ids were unique.
            vid = int(rec.get("id", rec["sysid"]))
            rows.setdefault(vid, []).append(rec)
            sysids.setdefault(vid, int(rec["sysid"]))
    out: dict[int, TruthTrack] = {}
    for vid, rs in rows.items():
        out[vid] = TruthTrack(
            vehicle_id=vid,
            sysid=sysids[vid],
            t=np.array([r["t"] for r in rs], dtype=np.float64),
            enu=np.array([r["enu"] for r in rs], dtype=np.float64).reshape(-1, 3),
            lat=np.array([r["lat"] for r in rs], dtype=np.float64),
            lon=np.array([r["lon"] for r in rs], dtype=np.float64),
            alt=np.array([r["alt"] for r in rs], dtype=np.float64),
            vel=np.array([r["vel"] for r in rs], dtype=np.float64).reshape(-1, 3),
            mode=tuple(str(r["mode"]) for r in rs),
            armed=np.array([bool(r["armed"]) for r in rs], dtype=bool),
        )
    return out


@dataclass(frozen=True)
class TruthAircraft:
    """One simulated aircraft's true track: t (T,) s since stub start, enu/vel (T, 3)."""

    icao: int
    callsign: str
    t: FloatArray
    enu: FloatArray
    vel: FloatArray

    def at(self, t_s: FloatArray) -> FloatArray:
        """ENU positions (M, 3) linearly interpolated at times ``t_s`` (M,)."""
        return np.stack([np.interp(t_s, self.t, self.enu[:, k]) for k in range(3)], axis=-1)


def read_truth_traffic(path: str | Path) -> dict[int, TruthAircraft]:
    """The aircraft records of a truth log, one TruthAircraft per ICAO address."""
    rows: dict[int, list[dict[str, object]]] = {}
    with Path(path).open(encoding="utf-8") as f:
        for line in f:
            if '"icao"' not in line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # the stub may be mid-write
            rows.setdefault(int(rec["icao"]), []).append(rec)
    return {
        icao: TruthAircraft(
            icao=icao,
            callsign=str(rs[0].get("callsign", "")),
            t=np.array([r["t"] for r in rs], dtype=np.float64),
            enu=np.array([r["enu"] for r in rs], dtype=np.float64).reshape(-1, 3),
            vel=np.array([r["vel"] for r in rs], dtype=np.float64).reshape(-1, 3),
        )
        for icao, rs in rows.items()
    }
