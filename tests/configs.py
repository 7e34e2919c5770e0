"""TOML config texts for the tests that run the daemon and the stub: shared tables, vehicle blocks."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TypeAlias

from companion.config import GeoPoint

__all__ = ["ORIGIN", "PLANNER", "STUB", "TomlValue", "header", "obstacle", "udpin", "udpout", "vehicle"]

TomlValue: TypeAlias = "bool | int | float | str | Path | Mapping[str, float]"
Point: TypeAlias = "tuple[float, float] | tuple[float, float, float]"

ORIGIN = GeoPoint(-35.363261, 149.165230, 584.0)  # the site the figures fly over
PLANNER: Mapping[str, TomlValue] = {"attraction_gain_per_s": 0.5, "goal_radius_m": 20.0}
STUB: Mapping[str, TomlValue] = {"position_estimate_s": 1.0, "takeoff_ready_s": 2.0}


def value(v: TomlValue) -> str:
    """``v`` as a TOML value: bools lower case, floats by repr, paths and strings quoted."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str | Path):
        return json.dumps(str(v))
    return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"


def table(head: str, keys: Mapping[str, TomlValue]) -> str:
    """``head`` (``[name]`` or ``[[name]]``) on its own line, then ``keys`` one a line, in order."""
    return f"\n{head}\n" + "".join(f"{k} = {value(v)}\n" for k, v in keys.items())


def enu(p: Point) -> dict[str, float]:
    """An ENU point as an inline table's keys: east_m, north_m and, when given, up_m."""
    return dict(zip(("east_m", "north_m", "up_m"), p, strict=False))


def header(*, origin: GeoPoint | None = ORIGIN, planner: Mapping[str, TomlValue] | None = None,
           stub: Mapping[str, TomlValue] | None = None,
           daemon: Mapping[str, TomlValue] | None = None) -> str:
    """[origin], [planner], [stub] and [daemon] with the keys given; a table None or empty is left out."""
    text = ""
    if origin is not None:
        text += table("[origin]", {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg,
                                 "alt_m": origin.alt_m})
    for name, keys in (("planner", planner), ("stub", stub), ("daemon", daemon)):
        if keys:
            text += table(f"[{name}]", keys)
    return text


def vehicle(system_id: int, link: str, *, goal: Point, start: Point | None = None,
            keys: Mapping[str, TomlValue] | None = None) -> str:
    """One [[vehicle]] block: system_id, link, ``keys`` in order, start (when given), goal."""
    block: dict[str, TomlValue] = {"system_id": system_id, "link": link, **(keys or {})}
    if start is not None:
        block["start"] = enu(start)
    block["goal"] = enu(goal)
    return table("[[vehicle]]", block)


def obstacle(center: tuple[float, float], danger_radius_m: float) -> str:
    """One [[obstacle]] block: center and danger_radius_m."""
    return table("[[obstacle]]", {"center": enu(center), "danger_radius_m": danger_radius_m})


def udpout(port: int) -> str:
    """The link that sends to ``port`` on loopback."""
    return f"udpout:127.0.0.1:{port}"


def udpin(port: int) -> str:
    """The link that listens on ``port`` on loopback."""
    return f"udpin:127.0.0.1:{port}"
