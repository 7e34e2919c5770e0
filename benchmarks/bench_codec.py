"""MAVLink codec cost per frame (µs): setpoints out and GLOBAL_POSITION_INT in, ours vs pymavlink.

Run: ``.venv/bin/python -m benchmarks.bench_codec [--frames 1000] [--repeat 5]``

Setpoints: pymavlink's ``set_position_target_local_ned_encode(...).pack``, our one-frame
encoder (``MavlinkPeer.velocity_setpoint``) and the batch the daemon uses per link and tick
(``MavlinkPeer.velocity_setpoints``), unsigned and signed. Positions: a stream of frames fed
to ``MavlinkPeer.receive`` (frame split, CRC, fields, SI conversion) against pymavlink's
``parse_buffer`` plus our ``convert`` on each message. Best of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import mavlink as mc

KEY = bytes(range(32))


def best_us(fn: Callable[[], object], frames: int, repeat: int) -> float:
    """Best wall time of ``fn`` over ``repeat`` runs, per frame, in µs."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best / frames * 1e6


def setpoint_figures(k: int, repeat: int) -> dict[str, float]:
    """µs per SET_POSITION_TARGET_LOCAL_NED, by encoder."""
    rng = np.random.default_rng(1)
    ts = rng.integers(1, 250, k)
    tc = np.ones(k, dtype=np.int64)
    vel = rng.normal(0.0, 5.0, (k, 3))
    yaw = np.full(k, np.nan)
    rows = list(zip(ts.tolist(), vel.tolist(), strict=True))
    mav = mavlink.MAVLink(None, srcSystem=mc.DAEMON_SYSTEM_ID, srcComponent=191)

    def pymav() -> None:
        for s, (vn, ve, vd) in rows:
            mav.set_position_target_local_ned_encode(
                0, s, 1, mc.MAV_FRAME_LOCAL_NED, mc.TYPE_MASK_VELOCITY, 0, 0, 0, vn, ve, vd,
                0, 0, 0, 0, 0).pack(mav)

    out: dict[str, float] = {"pymavlink encode + pack": best_us(pymav, k, repeat)}
    for label, signing in (("", None), (", signed", mc.Signing(KEY, required=True))):
        peer = mc.MavlinkPeer(signing=signing, now_unix_s=1.7e9)

        def one(p: mc.MavlinkPeer = peer) -> None:
            for s, v in rows:
                p.velocity_setpoint(s, 1, 0, tuple(v), None)

        def batch(p: mc.MavlinkPeer = peer) -> None:
            p.velocity_setpoints(ts, tc, 0, vel, yaw)

        out[f"ours, one frame{label}"] = best_us(one, k, repeat)
        out[f"ours, batch of {k}{label}"] = best_us(batch, k, repeat)
    return out


def position_figures(k: int, repeat: int) -> dict[str, float]:
    """µs per GLOBAL_POSITION_INT received, bytes to event."""
    tx = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    stream = b"".join(
        tx.global_position_int_encode(i, -353632610 + i, 1491652300, 584000, 10000, 120, -50,
                                      0, 9000).pack(tx) for i in range(k))

    def ours() -> None:
        assert len(mc.MavlinkPeer().receive(stream)) == k

    def pymav() -> None:
        msgs = mavlink.MAVLink(None).parse_buffer(stream) or []
        assert len([mc.convert(m) for m in msgs]) == k

    return {"ours, MavlinkPeer.receive": best_us(ours, k, repeat),
            "pymavlink parse_buffer + convert": best_us(pymav, k, repeat)}


def main() -> int:
    """Print µs per frame for each codec path."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"{'SET_POSITION_TARGET_LOCAL_NED out':<40} µs/frame")
    for name, us in setpoint_figures(args.frames, args.repeat).items():
        print(f"  {name:<38} {us:6.2f}")
    print(f"{'GLOBAL_POSITION_INT in':<40} µs/frame")
    for name, us in position_figures(args.frames, args.repeat).items():
        print(f"  {name:<38} {us:6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
