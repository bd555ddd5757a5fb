"""MAVSDK (the native binding, ``pip install mavsdk``) flies the simulator as it flies PX4.

Skipped when mavsdk is not installed. MAVSDK's own code paths check what a standard
client needs: discovery, health (SYS_STATUS bits, HOME_POSITION, pre-arm), arming,
takeoff with MIS_TAKEOFF_ALT set through the parameter protocol, offboard with its
background setpoint stream, landing and auto-disarm.
"""

from __future__ import annotations

import time

import pytest

from tests.sitl_process import SitlProcess, free_udp_ports

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(120)]


def _wait(pred, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_mavsdk_arm_takeoff_offboard_land():
    port = free_udp_ports(1)[0]
    with SitlProcess(speed=2.0, connect=False, api_ports=[port]) as sitl:
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        m = mavsdk.Mavsdk(cfg)
        try:
            m.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = m.first_autopilot(10.0)
            assert system is not None
            tel, act, off = Telemetry(system), Action(system), Offboard(system)
            health = _wait(lambda: (h := tel.health()).is_armable and h, 10, "is_armable")
            assert health.is_local_position_ok and health.is_home_position_ok
            act.set_takeoff_altitude(1.2)  # PARAM_SET MIS_TAKEOFF_ALT
            act.arm()
            _wait(tel.armed, 5, "armed")
            act.takeoff()
            _wait(lambda: tel.position_velocity_ned().position.down_m < -1.05, 20, "1.2 m")
            off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            time.sleep(0.8)  # MAVSDK streams the setpoint; > 1 s simulated at 2x
            off.start()
            for _ in range(30):
                off.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))
                time.sleep(0.05)
            pv = _wait(
                lambda: (p := tel.position_velocity_ned()).velocity.east_m_s > 0.7 and p,
                5,
                "east velocity",
            )
            assert abs(pv.velocity.north_m_s) < 0.3
            off.stop()
            act.land()
            _wait(lambda: not tel.armed(), 30, "disarm after landing")
            assert tel.position_velocity_ned().position.down_m > -0.15
        finally:
            m.destroy()
    assert sitl.exit_stats["vehicles"][0]["armed"] is False
