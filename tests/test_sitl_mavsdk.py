"""MAVSDK (the native binding, ``pip install mavsdk``) flies the simulator as it flies PX4.

Skipped when mavsdk is not installed. MAVSDK's own code paths check what a standard
client needs: discovery, health (SYS_STATUS bits, HOME_POSITION, pre-arm), arming,
takeoff with MIS_TAKEOFF_ALT set through the parameter protocol, offboard with its
background setpoint stream, landing and auto-disarm.
"""

from __future__ import annotations

import math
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
            # As MAVSDK's examples do: wait until armable *and* home is known (home may
            # arrive a moment after the vehicle reports armable).
            health = _wait(
                lambda: (h := tel.health()).is_armable and h.is_home_position_ok and h,
                10,
                "is_armable and is_home_position_ok",
            )
            assert health.is_local_position_ok and health.is_home_position_ok
            act.set_takeoff_altitude(1.2)  # PARAM_SET MIS_TAKEOFF_ALT
            act.arm()
            _wait(tel.armed, 5, "armed")
            act.takeoff()
            _wait(lambda: tel.position_velocity_ned().position.down_m < -1.05, 20, "1.2 m")
            # MAVSDK's canonical flow: one setpoint, then start() at once (PX4's check
            # asks only for a setpoint newer than COM_OF_LOSS_T).
            off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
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


# ------------------------------------------------- MAVSDK's canonical example flows


class _Client:
    """One MAVSDK instance on a fresh simulator; the plugins the examples use."""

    def __init__(self, sitl_speed: float = 3.0) -> None:
        from mavsdk.plugins.mission import Mission  # noqa: PLC0415
        from mavsdk.plugins.param import Param  # noqa: PLC0415

        port = free_udp_ports(1)[0]
        self.sitl = SitlProcess(speed=sitl_speed, connect=False, api_ports=[port]).start()
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        self.m = mavsdk.Mavsdk(cfg)
        try:
            self.m.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = self.m.first_autopilot(10.0)
            assert system is not None
            self.tel, self.act, self.off = Telemetry(system), Action(system), Offboard(system)
            self.mission, self.param = Mission(system), Param(system)
            _wait(lambda: self.tel.health().is_armable, 10, "is_armable")
        except BaseException:
            self.close()
            raise

    def pv(self):
        return self.tel.position_velocity_ned()

    def takeoff(self, alt: float = 1.2) -> None:
        self.act.set_takeoff_altitude(alt)
        self.act.arm()
        self.act.takeoff()
        _wait(lambda: self.pv().position.down_m < -(alt - 0.15), 20, f"{alt} m")

    def land_and_disarm(self) -> None:
        self.act.land()
        _wait(lambda: not self.tel.armed(), 30, "disarm after landing")

    def close(self) -> None:
        self.m.destroy()
        self.sitl.stop()

    def __enter__(self) -> _Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def test_mavsdk_takeoff_and_land_and_params():
    """MAVSDK's takeoff_and_land example, and param get/set (param plugin, action's
    RTL altitude: PARAMETER_ERROR before RTL_RETURN_ALT existed)."""
    with _Client() as c:
        assert c.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
        c.param.set_param_float("MIS_TAKEOFF_ALT", 1.5)
        assert c.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(1.5)
        assert c.param.get_param_int("COM_OBL_RC_ACT") == 0
        c.param.set_param_int("COM_OBL_RC_ACT", 4)
        assert c.param.get_param_int("COM_OBL_RC_ACT") == 4
        c.act.set_return_to_launch_altitude(15.0)
        assert c.act.get_return_to_launch_altitude() == pytest.approx(15.0)
        every = c.param.get_all_params()
        names = {p.name for p in every.float_params} | {p.name for p in every.int_params}
        assert {"MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "CAL_GYRO0_ID"} <= names
        c.act.arm()
        c.act.takeoff()  # to MIS_TAKEOFF_ALT, 1.5 m
        _wait(lambda: c.pv().position.down_m < -1.35, 20, "1.5 m")
        time.sleep(0.5)
        c.land_and_disarm()
        assert c.pv().position.down_m > -0.15


def test_mavsdk_offboard_velocity_ned_body_position_then_rtl():
    """MAVSDK's offboard_velocity_ned / _body and offboard_position_ned examples, then
    return_to_launch: lands at home, disarms."""
    from mavsdk.plugins.offboard import PositionNedYaw, VelocityBodyYawspeed  # noqa: PLC0415

    with _Client() as c:
        c.takeoff(1.2)
        c.off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        c.off.start()
        c.off.set_velocity_ned(VelocityNedYaw(0.0, 0.8, 0.0, 90.0))  # east, facing east
        _wait(lambda: c.pv().velocity.east_m_s > 0.6, 5, "east velocity")
        assert abs(c.pv().velocity.north_m_s) < 0.3
        _wait(lambda: abs(c.tel.heading().heading_deg - 90.0) < 10.0, 5, "heading east")
        # Body frame: forward is where the nose points (east now).
        c.off.set_velocity_body(VelocityBodyYawspeed(0.8, 0.0, 0.0, 0.0))
        _wait(lambda: c.pv().velocity.east_m_s > 0.6, 5, "forward = east")
        c.off.set_velocity_body(VelocityBodyYawspeed(0.0, -0.8, 0.0, 0.0))  # left = north
        _wait(lambda: c.pv().velocity.north_m_s > 0.6, 5, "left = north")
        # Position NED: fly to a point and stay there.
        c.off.set_position_ned(PositionNedYaw(1.0, 1.0, -1.5, 0.0))

        def there():
            p = c.pv().position
            return (
                abs(p.north_m - 1.0) < 0.15
                and abs(p.east_m - 1.0) < 0.15
                and abs(p.down_m + 1.5) < 0.15
            )

        _wait(there, 15, "position setpoint")
        c.off.stop()
        home = c.tel.home()
        c.act.return_to_launch()
        _wait(lambda: not c.tel.armed(), 40, "RTL landing and disarm")
        p = c.pv().position
        assert math.hypot(p.north_m, p.east_m) < 0.5 and p.down_m > -0.15
        assert home.relative_altitude_m == pytest.approx(0.0, abs=0.2)


def test_mavsdk_mission_upload_fly_download():
    """MAVSDK's mission example: upload, arm, start, wait until finished, download."""
    from mavsdk.plugins.mission import MissionItem, MissionPlan  # noqa: PLC0415

    nan = math.nan
    with _Client(sitl_speed=4.0) as c:
        home = c.tel.home()
        dlat = math.degrees(2.0 / 6371000.0)
        dlon = math.degrees(1.0 / (6371000.0 * math.cos(math.radians(home.latitude_deg))))
        points = [
            (home.latitude_deg + dlat, home.longitude_deg, 1.5),
            (
                home.latitude_deg + dlat,
                home.longitude_deg + dlon,
                1.0,
            ),
        ]
        items = [
            MissionItem(
                lat,
                lon,
                alt,
                1.0,
                True,
                nan,
                nan,
                MissionItem.CameraAction.NONE,
                nan,
                nan,
                0.3,
                nan,
                nan,
                MissionItem.VehicleAction.NONE,
            )
            for lat, lon, alt in points
        ]
        c.mission.set_return_to_launch_after_mission(True)
        c.mission.upload_mission(MissionPlan(items))
        c.act.arm()
        c.mission.start_mission()
        far = [0.0, 0.0]

        def finished():
            p = c.pv().position
            far[0], far[1] = max(far[0], p.north_m), max(far[1], p.east_m)
            return c.mission.is_mission_finished()

        _wait(finished, 60, "mission finished")
        assert far[0] > 1.7 and far[1] > 0.7  # both waypoints were flown to
        _wait(lambda: not c.tel.armed(), 40, "RTL after the mission, disarm")
        p = c.pv().position
        assert math.hypot(p.north_m, p.east_m) < 0.5
        got = c.mission.download_mission().mission_items
        assert len(got) == 2
        for item, (lat, lon, alt) in zip(got, points):
            assert item.latitude_deg == pytest.approx(lat, abs=1e-7)
            assert item.longitude_deg == pytest.approx(lon, abs=1e-7)
            assert item.relative_altitude_m == pytest.approx(alt, abs=1e-3)
        c.mission.clear_mission()
        assert c.mission.download_mission().mission_items == []
