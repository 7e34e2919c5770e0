"""What a re-tasked vehicle's flight log must show, shared by the control-socket and MQTT tests.

Each change takes effect at the next tick: after goto the command turns towards the new goal
(at the planner's turn rate) and keeps turning until it points there; after hold it slows
down, stops and stays put. Vehicle 0 of each step record is the one re-tasked.
"""

from __future__ import annotations

import math
from typing import Any

TICK_S = 0.1
LATE_TICK_S = 2 * TICK_S + 0.05  # the next tick's record comes at the latest this long after
TURN_RATE_DEG_S = 30.0  # the planner's default turn rate


def steps_around(recs: list[dict[str, Any]], t: float) -> tuple[list[float], list[float]]:
    """The last command sent before ``t`` and the first after it (vehicle 0, ENU m/s)."""
    before = after = None
    for r in recs:
        if r["type"] != "step" or r["vehicles"][0]["cmd"] is None:
            continue
        if r["t"] <= t:
            before = r
        elif after is None:
            after = r
    assert before is not None and after is not None
    # ``after`` is the very next tick's record (callers check that it already obeys); it is
    # due within one tick, and a loaded host may start it up to another tick late.
    assert after["t"] - t <= LATE_TICK_S
    return before["vehicles"][0]["cmd"], after["vehicles"][0]["cmd"]


def event(recs: list[dict[str, Any]], detail_start: str) -> dict[str, Any]:
    """The one ``retask`` event whose detail starts so."""
    (e,) = [r for r in recs if r["type"] == "event" and r["event"] == "retask"
            and str(r["detail"]).startswith(detail_start)]
    return e


def retasks(recs: list[dict[str, Any]]) -> list[str]:
    """The details of every ``retask`` event, in order (a refused command leaves none)."""
    return [r["detail"] for r in recs if r["type"] == "event" and r["event"] == "retask"]


def check_goto_turns_left(recs: list[dict[str, Any]]) -> None:
    """After the goto, cruising east, the next command turns left and keeps heading there."""
    g = event(recs, "goto")
    b, a = steps_around(recs, g["t"])
    assert math.hypot(b[0], b[1]) > 5.0 and abs(b[1]) < 0.5  # it was cruising east
    turn = math.degrees(math.atan2(a[1], a[0]) - math.atan2(b[1], b[0]))
    assert a[1] > b[1] + 0.01 and 0.0 < turn <= TURN_RATE_DEG_S * TICK_S + 0.5, (b, a)
    later = [r["vehicles"][0]["cmd"] for r in recs if r["type"] == "step"
             and g["t"] + 2.0 < r["t"] < g["t"] + 3.5 and r["vehicles"][0]["cmd"]]
    assert later and all(c[1] > 0.15 * math.hypot(c[0], c[1]) for c in later), later


def check_hold_stops(recs: list[dict[str, Any]], within_s: float = 6.0) -> None:
    """After the hold the next command is slower, and within ``within_s`` it has stopped there."""
    h = event(recs, "hold")
    b, a = steps_around(recs, h["t"])
    assert math.hypot(a[0], a[1]) < math.hypot(b[0], b[1]) - 0.1, (b, a)
    after = [r["vehicles"][0] for r in recs if r["type"] == "step" and h["t"] < r["t"]
             < h["t"] + 8.0]
    speed = [math.hypot(v["vel"][0], v["vel"][1]) for v in after]
    stop = next(k for k, s in enumerate(speed) if s < 0.5)  # StopIteration: it never stopped
    assert stop * TICK_S < within_s
    held_at = after[stop]["pos"]
    assert all(math.dist(v["pos"][:2], held_at[:2]) < 3.0 and s < 1.0
               for v, s in zip(after[stop:], speed[stop:], strict=True)), speed[stop:]
