"""Conformance with an independent MAVLink implementation: MAVSDK (mavsdk 4.x) flies the stub."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sitl_stub.truth import read_truth_log
from tests.stub_process import StubProcess, free_udp_ports

pytestmark = pytest.mark.integration
TEST_TIMEOUT_S = 30.0


async def first(gen: Any) -> Any:
    """The next item of a MAVSDK subscription."""
    async for item in gen:
        return item
    raise AssertionError("subscription ended")


async def position_when(tel: TelemetryAsync, ok: Any, within_s: float = 8.0) -> Any:
    async def wait() -> Any:
        async for p in tel.subscribe_position():
            if ok(p):
                return p
        raise AssertionError("subscription ended")

    return await asyncio.wait_for(wait(), within_s)


async def retry(call: Any, within_s: float = 6.0) -> None:
    """MAVSDK raises on a refusal: retry until accepted (the stub's readiness is staged)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + within_s
    while True:
        try:
            await call()
            return
        except Exception:
            if loop.time() > end:
                raise
            await asyncio.sleep(0.5)


def stub_args(autopilot: str, tmp_path: Path) -> tuple[list[str], int, Path]:
    base, out = free_udp_ports(2)
    truth = tmp_path / "truth.jsonl"
    args = ["--vehicles", "1", "--base-port", str(base), "--out", f"udp:127.0.0.1:{out}",
            "--autopilot", autopilot, "--truth-log", str(truth),
            "--position-estimate-s", "1", "--takeoff-ready-s", "2"]
    return args, out, truth


async def connect(out_port: int) -> tuple[Mavsdk, Any]:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpin://0.0.0.0:{out_port}")
    system = await m.first_autopilot(timeout_s=8.0)
    assert system is not None, "MAVSDK did not discover the stub as an autopilot"
    return m, system


async def test_mavsdk_discovers_reads_position_arms_and_takes_off(tmp_path: Path) -> None:
    args, out, truth = stub_args("ardupilot", tmp_path)
    with StubProcess(args) as stub:
        m, system = await connect(out)
        try:
            async with asyncio.timeout(TEST_TIMEOUT_S):
                assert await system.get_system_id() == 1
                assert await system.has_autopilot()
                tel, act = TelemetryAsync(system), ActionAsync(system)
                # ArduCopter's SRn_* defaults stream nothing until asked: ask as a client must.
                await tel.set_rate_position(10.0)
                await tel.set_rate_in_air(2.0)
                ground = await position_when(tel, lambda p: abs(p.latitude_deg) > 1.0)
                await retry(act.arm)
                assert await first(tel.subscribe_armed())
                await retry(act.takeoff)
                hover = await position_when(tel, lambda p: p.relative_altitude_m > 1.5, 10.0)
                assert hover.relative_altitude_m < 3.0
                await asyncio.sleep(3.0)
                settled = await first(tel.subscribe_position())
                assert await first(tel.subscribe_in_air())
        finally:
            m.destroy()
        assert stub.stop() == 0
    track = read_truth_log(truth)[1]
    # Telemetry matches the truth: on the ground exactly, in hover within centimetres.
    assert ground.latitude_deg == pytest.approx(track.lat[0], abs=2e-7)
    assert ground.longitude_deg == pytest.approx(track.lon[0], abs=2e-7)
    assert ground.absolute_altitude_m == pytest.approx(track.alt[0], abs=0.01)
    assert settled.relative_altitude_m == pytest.approx(track.enu[-1, 2], abs=0.05)
    assert settled.absolute_altitude_m == pytest.approx(track.alt[-1], abs=0.05)
    assert track.armed[-1] and track.mode[-1] == "GUIDED"


async def test_mavsdk_px4_offboard_velocity(tmp_path: Path) -> None:
    args, out, truth = stub_args("px4", tmp_path)
    with StubProcess(args) as stub:
        m, system = await connect(out)
        try:
            async with asyncio.timeout(TEST_TIMEOUT_S):
                tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
                await position_when(tel, lambda p: abs(p.latitude_deg) > 1.0)
                await retry(act.arm)
                await retry(act.takeoff)
                await position_when(tel, lambda p: p.relative_altitude_m > 2.2, 10.0)
                await off.set_velocity_ned(VelocityNedYaw(2.0, 1.0, 0.0, 0.0))
                await asyncio.sleep(1.3)  # PX4 wants the stream running before the switch
                await off.start()
                assert await off.is_active()
                await asyncio.sleep(4.0)
                vel = await first(tel.subscribe_velocity_ned())
                await off.stop()
        finally:
            m.destroy()
        assert stub.stop() == 0
    track = read_truth_log(truth)[1]
    assert "OFFBOARD" in track.mode
    k = max(i for i, md in enumerate(track.mode) if md == "OFFBOARD")
    v = track.vel[k]
    assert v[1] == pytest.approx(2.0, abs=0.2) and v[0] == pytest.approx(1.0, abs=0.2)
    assert vel.north_m_s == pytest.approx(2.0, abs=0.2)
    first_off = track.mode.index("OFFBOARD")
    moved = track.enu[k, :2] - track.enu[first_off, :2]
    assert np.hypot(*moved) > 4.0


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
async def test_mavsdk_mission_raw_uploads_and_downloads_a_mission_and_a_fence(
        tmp_path: Path, autopilot: str) -> None:
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync

    def item(seq: int, command: int, p1: float, x: int, y: int, z: float, mtype: int,
             frame: int = 6) -> MissionItem:
        return MissionItem(seq=seq, frame=frame, command=command, current=int(seq == 0),
                           autocontinue=1, param1=p1, param2=0.0, param3=0.0, param4=0.0,
                           x=x, y=y, z=z, mission_type=mtype)

    lat, lon = -353632610, 1491652300
    mission = [item(0, 16, 0.0, lat, lon, 20.0, 0), item(1, 16, 5.0, lat + 500, lon, 20.0, 0),
               item(2, 178, 1.0, 0, 0, 0.0, 0), item(3, 21, 0.0, lat + 900, lon, 0.0, 0)]
    fence = [item(0, 5003, 300.0, lat, lon, 0.0, 1, frame=0)]
    args, out, _ = stub_args(autopilot, tmp_path)
    with StubProcess(args) as stub:
        m, system = await connect(out)
        try:
            async with asyncio.timeout(TEST_TIMEOUT_S):
                raw = MissionRawAsync(system)
                await retry(lambda: raw.upload_mission(mission))
                await retry(lambda: raw.upload_geofence(fence))
                got = await raw.download_mission()
        finally:
            m.destroy()
        assert stub.stop() == 0
    want = [(i.seq, i.command, i.param1, i.x, i.y, i.z) for i in mission]
    if autopilot == "ardupilot":
        # ArduCopter's item 0 downloads as home (AMSL, frame GLOBAL) whatever was uploaded
        # there (measured on ArduCopter SITL by tests/probes.py): here the vehicle's start.
        assert got[0].frame == 0 and got[0].z == pytest.approx(584.0, abs=0.01)
        want[0] = (0, 16, 0.0, lat, lon, got[0].z)
    assert [(i.seq, i.command, i.param1, i.x, i.y, i.z) for i in got] == want
