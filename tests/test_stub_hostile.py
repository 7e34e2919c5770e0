"""Pure tier: impossible command params never raise in either personality; every one is acked."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_stub.vehicle import Personality
from tests.stub_harness import Harness, fly_to_hover

M = mavlink
COMMANDS = (
    M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_CHANGE_SPEED,
    M.MAV_CMD_CONDITION_YAW, M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_GET_HOME_POSITION,
)
VALUES = (math.nan, math.inf, -math.inf, -1.0, 0.0, 1e30, 4.0)


@pytest.mark.parametrize("personality", [Personality.ARDUPILOT, Personality.PX4])
def test_impossible_params_are_answered_not_raised(personality: Personality) -> None:
    h = Harness(personality=personality)
    g = h.peer()
    if personality is Personality.ARDUPILOT:
        fly_to_hover(h, g)
    else:
        h.run(1.2)
    for cmd, (a, b) in itertools.product(COMMANDS, itertools.combinations(VALUES, 2)):
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM and a == 0.0:
            continue  # a disarm in flight would only end the test's flight
        assert g.command(cmd, a, b, a, b, b, a, b) is not None, (cmd, a, b)
        res = g.command_int(cmd, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, a, b, a, b,
                            x=2**31 - 1, y=-(2**31), z=b)
        assert res is not None, (cmd, a, b)
    for rate, start in itertools.product((0, 1, 65535), (0, 1, 2, 255)):
        g.send(g.tx.request_data_stream_encode(1, 1, 255, rate, start))
    g.send(g.tx.file_transfer_protocol_encode(0, 1, 1, [255] * 251))
    h.run(1.0)
    assert np.isfinite(h.world.pos).all() and np.isfinite(h.world.vel).all()
