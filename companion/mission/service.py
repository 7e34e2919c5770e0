"""The autopilots' missions and fence, downloaded beside the tick and applied to the fleet.

``MissionService`` is sans-IO: mission events in (with the time they arrived), requests out
as encoders for the vehicle's link (``poll``), results applied through the fleet
(``Fleet.set_route``) and ``apply_geometry``. A vehicle keeps flying its current target
while a download runs, fails or is refused; only a complete, checked plan replaces it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion import mavlink as mc
from companion.config import Config, GeometryConfig, RoutePoint
from companion.fleet import Fleet, LinkState, Vehicle
from companion.geodesy import EnuFrame
from companion.geometry.shapes import ShapeIndex, circles_violation, polygon_problem
from companion.mission.items import Unflyable, fence_geometry, mission_plan
from companion.mission.protocol import (
    DownloadState,
    MissionDownload,
    MissionType,
    Request,
    RequestItem,
    RequestList,
)
from companion.scenario import obstacles_of, resolve_point, shapes_of

DOWNLOAD_RETRY_S = 10.0  # a failed or refused download is tried again after this long

Encoder = Callable[[mc.MavlinkPeer], bytes]
Send = Callable[[Vehicle, Encoder], None]
Event = Callable[[int | None, str, Any], None]


def _encoder(v: Vehicle, r: Request) -> Encoder:
    """The frame of one request, made with the peer that reaches ``v``."""
    sysid, compid = v.sysid, v.compid
    if isinstance(r, RequestList):
        return lambda p: p.mission_request_list(sysid, compid, r.mission_type)
    if isinstance(r, RequestItem):
        return lambda p: p.mission_request_int(sysid, compid, r.seq, r.mission_type)
    return lambda p: p.mission_ack(sysid, compid, r.result, r.mission_type)


def target_problems(cfg: Config, frame: EnuFrame, points: tuple[RoutePoint, ...]) -> list[str]:
    """Why route points cannot be targets: ``point k: inside an obstacle`` / outside the fence."""
    if not points:
        return []
    xy = np.array([resolve_point(p.point, frame)[:2] for p in points], dtype=np.float64)
    obs = obstacles_of(cfg, frame)
    inside = circles_violation(xy, obs.centers, obs.radii)
    shapes = shapes_of(cfg, frame)
    index = ShapeIndex(shapes) if not shapes.empty else None
    bad = index.violation(xy) if index is not None else np.zeros(len(points), dtype=bool)
    out = []
    for k in np.flatnonzero(inside | bad).tolist():
        why = "inside an obstacle" if inside[k] else "inside a keep-out polygon or outside the fence"
        out.append(f"point {k + 1} ({np.round(xy[k], 1).tolist()}): {why}")
    return out


MISSION_TOTAL_UNSUPPORTED = 0  # MISSION_CURRENT.total: "0: Not supported"
MISSION_TOTAL_NONE = 0xFFFF  # "UINT16_MAX if no mission is present on the vehicle"


def _home_item(v: Vehicle) -> bool:
    """True when the vehicle's mission item 0 is its home (ArduPilot), not a mission item."""
    return v.hb is not None and v.hb.autopilot == mc.MAV_AUTOPILOT_ARDUPILOTMEGA


def reported_totals(total: int, *, home_item: bool, supported: bool) -> frozenset[int] | None:
    """The MISSION_COUNTs a MISSION_CURRENT total may stand for, or None when it tells nothing.

    The field leaves out a home item 0 (ArduPilot: send_mission_current, "exclude home
    location from the count"), so ArduPilot's 3 is a download of 4 items. UINT16_MAX is "no
    mission"; 0 is "not supported" unless the vehicle has reported a non-zero total before
    (``supported``): then it is an empty plan, which ArduPilot downloads as home only (1 item)
    or, after MISSION_CLEAR_ALL, as 0 items (measured on ArduCopter SITL): the same plan.
    """
    if total == MISSION_TOTAL_NONE or (total == MISSION_TOTAL_UNSUPPORTED and supported):
        return frozenset({0, 1}) if home_item else frozenset({0})
    if total == MISSION_TOTAL_UNSUPPORTED:
        return None
    return frozenset({total + 1 if home_item else total})


@dataclass
class _Plan:
    """One download target: a vehicle's mission, or the fleet's fence from one vehicle."""

    dl: MissionDownload
    next_try_s: float = 0.0
    total: int = -1  # items in the plan last downloaded (-1: none yet)
    total_supported: bool = False  # MISSION_CURRENT has carried a real total
    reported: set[tuple[int, int]] = field(default_factory=set)  # (seq, command) told once


class MissionService:
    """Mission downloads for vehicles with ``mission = "autopilot"``, the fence for ``[fence]``."""

    def __init__(self, cfg: Config, fleet: Fleet, send: Send, event: Event,
                 apply_geometry: Callable[[GeometryConfig], None]) -> None:
        self.cfg = cfg
        self.fleet = fleet
        self._send = send
        self._event = event
        self._apply_geometry = apply_geometry
        self.missions: dict[int, _Plan] = {
            v.vid: _Plan(MissionDownload(v.sysid, v.compid, MissionType.MISSION))
            for v in fleet.by_slot if v.cfg.mission == "autopilot"}
        self.fence: _Plan | None = None  # downloaded from the first vehicle heard
        self.fence_vid: int | None = None
        self.fence_geometry: GeometryConfig | None = None  # the last one kept

    @property
    def wants_fence(self) -> bool:
        """True when ``[fence]`` comes from the autopilot."""
        return self.cfg.geometry.fence_source == "autopilot"

    @property
    def active(self) -> bool:
        """True when there is anything to download."""
        return bool(self.missions) or self.wants_fence

    # Events in

    def receive(self, ev: mc.MissionEvent, now: float, link: str | None) -> None:
        """One mission event from ``link``; the ones of no download are counted by the fleet."""
        v = self.fleet.find(link, ev.sysid)
        if v is None or ev.compid != v.compid:
            self.fleet.rejected["mission_unknown_system"] += 1
            return
        plan = self.missions.get(v.vid)
        if isinstance(ev, mc.MissionCurrent):
            if plan is not None and plan.total >= 0:
                told = reported_totals(ev.total, home_item=_home_item(v),
                                       supported=plan.total_supported)
                plan.total_supported |= ev.total not in (MISSION_TOTAL_UNSUPPORTED, MISSION_TOTAL_NONE)
                if told is not None and plan.total not in told:
                    self._changed(v, plan, now, f"the plan now has {ev.total} items")
            return
        for p, kind in ((plan, "mission"), (self.fence if self.fence_vid == v.vid else None,
                                            "fence")):
            if p is None or p.dl.mission_type != ev.mission_type:
                continue
            self._out(v, p.dl.receive(ev, now))
            self._settle(v, p, kind, now)

    def _changed(self, v: Vehicle, plan: _Plan, now: float, why: str) -> None:
        self._event(v.vid, "mission", f"changed on the autopilot ({why}): downloading again")
        plan.total = -1
        if plan.dl.busy:
            self._out(v, plan.dl.changed(now))
        else:
            self._out(v, plan.dl.start(now))

    def _out(self, v: Vehicle, reqs: list[Request]) -> None:
        for r in reqs:
            self._send(v, _encoder(v, r))

    # Time

    def poll(self, now: float) -> None:
        """Start downloads that are due; ask again where an answer is overdue."""
        for vid, plan in self.missions.items():
            v = self.fleet.vehicles[vid]
            self._step(v, plan, "mission", now)
        if self.wants_fence:
            if self.fence is None:
                first = next((v for v in self.fleet.by_slot if self._ready(v)), None)
                if first is None:
                    return
                self.fence_vid = first.vid
                self.fence = _Plan(MissionDownload(first.sysid, first.compid, MissionType.FENCE))
            assert self.fence_vid is not None
            self._step(self.fleet.vehicles[self.fence_vid], self.fence, "fence", now)

    @staticmethod
    def _ready(v: Vehicle) -> bool:
        return v.state is LinkState.HEALTHY and v.hb is not None and v.pos is not None

    def _step(self, v: Vehicle, plan: _Plan, kind: str, now: float) -> None:
        dl = plan.dl
        if dl.busy:
            self._out(v, dl.poll(now))
            self._settle(v, plan, kind, now)
        elif plan.total < 0 and now >= plan.next_try_s and self._ready(v):
            self._out(v, dl.start(now))

    def reload(self, cfg: Config, now: float) -> None:
        """SIGHUP: take the new config and download every plan again."""
        self.cfg = cfg
        for vid, plan in self.missions.items():
            self._out(self.fleet.vehicles[vid], plan.dl.start(now))
        if self.fence is not None and self.fence_vid is not None:
            self._out(self.fleet.vehicles[self.fence_vid], self.fence.dl.start(now))

    def carry(self, new: Config) -> Config:
        """A reloaded config with the fence last downloaded (until the new download lands)."""
        g = self.fence_geometry
        if g is None or new.geometry.fence_source != "autopilot":
            return new
        return dataclasses.replace(new, geometry=dataclasses.replace(
            new.geometry, fence=g.fence, exclusions=g.exclusions))

    # Results

    def _settle(self, v: Vehicle, plan: _Plan, kind: str, now: float) -> None:
        dl = plan.dl
        if dl.state is DownloadState.FAILED:
            dl.take(now)
            plan.next_try_s = now + DOWNLOAD_RETRY_S
            self._event(v.vid, kind, f"download failed: {dl.reason}; keeps its target, "
                        f"trying again in {DOWNLOAD_RETRY_S:g} s")
        elif dl.state is DownloadState.DONE:
            plan.total = dl.count
            items = dl.take(now)
            if kind == "mission":
                self._mission(v, plan, items, now)
            else:
                self._fence(plan, items)

    def _report(self, vid: int, plan: _Plan, bad: tuple[Unflyable, ...], what: str) -> None:
        for u in bad:
            if (u.seq, u.command) not in plan.reported:
                plan.reported.add((u.seq, u.command))
                self._event(vid, "mission_item", f"{u.line()}; {what}")

    def _mission(self, v: Vehicle, plan: _Plan, items: list[mc.MissionItem], now: float) -> None:
        f = self.fleet
        pos = v.pos
        home = pos.alt_m - pos.rel_alt_m if pos is not None else float("nan")
        mp = mission_plan(items, home_amsl_m=home, auto_takeoff=self.cfg.daemon.auto_takeoff,
                          home_item=_home_item(v))
        refuse = self.cfg.daemon.mission_unsupported == "refuse"
        self._report(v.vid, plan, mp.unflyable, "mission refused" if refuse else "skipped")
        if refuse and mp.unflyable:
            self._event(v.vid, "mission", f"refused: {len(mp.unflyable)} item(s) it cannot "
                        "fly ([daemon] mission_unsupported = \"refuse\"); keeps its target")
            return
        if not mp.points:
            self._event(v.vid, "mission", f"{len(items)} item(s), nothing to fly; keeps its target")
            return
        if f.frame is None:
            return
        why = target_problems(self.cfg, f.frame, mp.points)
        if why:
            self._event(v.vid, "mission", f"refused: {why[0]}; keeps its target")
            return
        f.set_route(v, mp.points, "autopilot", now)
        seqs = [p.seq for p in mp.points]
        self._event(v.vid, "mission", f"{len(mp.points)} legs from the autopilot "
                    f"(items {seqs}, {len(items)} downloaded)")

    def _fence(self, plan: _Plan, items: list[mc.MissionItem]) -> None:
        g, bad = fence_geometry(items)
        vid = self.fence_vid
        assert vid is not None
        self._report(vid, plan, bad, "left out of the fence")
        frame = self.fleet.frame
        if frame is None:
            return
        zones = ([g.fence] if g.fence is not None else []) + list(g.exclusions)
        for z in zones:
            if z.polygon:
                ring = np.array([resolve_point(p, frame)[:2] for p in z.polygon])
                why = polygon_problem(ring)
                if why:
                    self._event(vid, "fence", f"refused: {z.name}: {why}; the fence is unchanged")
                    return
        self.fence_geometry = g
        self._apply_geometry(g)
        kind = "none" if g.fence is None else "polygon" if g.fence.polygon else "circle"
        self._event(vid, "fence", f"kept from the autopilot: inclusion {kind}, "
                    f"{len(g.exclusions)} exclusion zone(s) ({len(items)} items)")
