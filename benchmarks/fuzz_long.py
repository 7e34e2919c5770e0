"""`scripts/fuzz`: a long seeded fuzz of the daemon's and the stub's sans-IO input paths.

Feeds N hostile datagrams (benchmarks.fuzzgen.random_datagram) to the daemon core (Link ->
MavlinkPeer -> Fleet, planner every 10th) and to a hovering stub vehicle; fails on any
exception, a non-finite planner input or an uncounted frame. Prints counts by reason.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from benchmarks import fuzzgen as fg
from benchmarks.progress import track


def main(argv: list[str] | None = None) -> int:
    """Run the fuzz; exit 1 on the first broken invariant."""
    from tests.stub_harness import DT
    from tests.test_fuzz_daemon_input import VALID, Rig, accounted
    from tests.test_fuzz_stub_input import hovering_now

    ap = argparse.ArgumentParser(prog="fuzz", description=__doc__)
    ap.add_argument("--datagrams", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    rig = Rig()
    rig.feed(VALID[0])
    rig.feed(VALID[1])
    stub_valid = [fg.frame_v2(84, fg.setpoint_payload((0, 0, 0, 1.0, 2.0, 0, 0, 0, 0, 0, 0)),
                              255, 190)]
    t0 = time.perf_counter()
    n_stub = 0
    for i in track(range(a.datagrams), "fuzz", unit="datagrams"):
        d = fg.random_datagram(rng, (*fg.DAEMON_IDS, 30), (1, 2, 3, 9, 255), VALID)
        rig.plan = i % 10 == 0
        rig.feed(d)
        if i % 4 == 0:  # the stub path is slower (physics per datagram): a quarter of them
            h = hovering_now()
            s = fg.random_datagram(rng, fg.STUB_IDS, (255,), stub_valid)
            h.vehicles[0].receive_bytes(s, h.t, "gcs")
            h.t += DT
            h.world.step(h.t)
            for v in h.vehicles:
                v.tick(h.t)
            h.collect()
            assert np.all(np.isfinite(h.world.pos)) and np.all(np.isfinite(h.world.vel))
            n_stub += 1
    c = rig.link.counters
    assert accounted(c) == c.frames, (accounted(c), c.frames)
    dt = time.perf_counter() - t0
    print(f"daemon core: {a.datagrams} datagrams, {c.bytes_in} bytes, {c.frames} frames in "
          f"{dt:.0f} s: decoded {c.decoded}, unwanted {c.dropped_unwanted}, unknown id "
          f"{c.unknown_id}, bad crc {c.bad_crc}, garbage bytes {c.garbage_bytes}, rejected "
          f"{dict(c.rejected)}, fleet rejected {dict(rig.fleet.rejected)}")
    print(f"stub vehicle: {n_stub} datagrams, counters {hovering_now().vehicles[0].counters}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
