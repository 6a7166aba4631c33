"""Heading commands as they arrive at the autopilot: after the wire's float32, always within [0, 360)."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.actuation import Actuator, Setpoint, SetpointMode


@pytest.mark.parametrize("mode", [SetpointMode.PLANE, SetpointMode.YAW])
@pytest.mark.parametrize("heading_rad", [0.0, math.nextafter(2 * math.pi, 0.0), 2 * math.pi - 1e-9, math.pi])
def test_heading_on_the_wire_is_below_360(mode, heading_rad):
    """ArduPlane 4.5.7 SITL answers DENIED to GUIDED_CHANGE_HEADING 360.0: a heading a hair under
    2π must not round up to it in float32."""
    message = Actuator(mode, 1).command(Setpoint(mode, heading_rad, 20.0), 0)
    sender = mavlink2.MAVLink(None, srcSystem=1, srcComponent=196)
    decoded = mavlink2.MAVLink(None).decode(bytearray(message.pack(sender)))
    heading_deg = decoded.param2 if mode is SetpointMode.PLANE else decoded.param1
    assert 0.0 <= heading_deg < 360.0
    assert math.remainder(heading_deg - math.degrees(heading_rad), 360.0) == pytest.approx(0.0, abs=1e-3)
