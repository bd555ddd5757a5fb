"""Range sensors on the wire (real simulator process, 127.0.0.1): the obstacle
component's heartbeat and component ids, OBSTACLE_DISTANCE sectors, anonymous
OBSTACLE_DISTANCE_3D returns in body FRD and single-beam DISTANCE_SENSOR readings, and
the commander's CloudObstacles turning them into tracked obstacles with the vehicle pose
at the scan time."""

from __future__ import annotations

import time

import numpy as np
import pytest

from bridge.connection import Link, mavlink
from bridge.obstacles import CloudObstacles
from flightvf.scenario import builtin
from tests.sitl_process import SitlProcess, free_udp_ports

pytestmark = pytest.mark.timeout(120) if hasattr(pytest.mark, "timeout") else []


def _pump_until(link: Link, seconds: float, each=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.wait(0.02)
        link.pump()
        if each is not None:
            each()


def _collect(link: Link, kinds: set[str]) -> dict[str, list]:
    got: dict[str, list] = {k: [] for k in kinds}
    for k in kinds:
        link.on(k, lambda m, k=k: got[k].append(m))
    return got


def test_obstacle_component_heartbeat_sectors_and_tracked_velocity():
    sc = builtin("paper-2d-dynamic")
    (port,) = free_udp_ports(1)
    args = ["--lidar", "n_azimuth=720,rate=10.0", "--no-points", "--no-poses"]
    with SitlProcess("paper-2d-dynamic", speed=2.0, connect=False, api_ports=[port], args=args):
        link = Link(f"udpin:127.0.0.1:{port}")
        try:
            got = _collect(link, {"HEARTBEAT", "OBSTACLE_DISTANCE", "ODOMETRY"})
            cloud = CloudObstacles(2, tracker={"sigma": 0.03, "q": 0.5, "cluster_distance": 0.35,
                                               "yaw_rate": False,
                                               "min_points": 1})  # fmt: skip
            cloud.attach(link, np.zeros(3))
            err, ref = [], []
            ob = sc.obstacles[0]

            def check() -> None:
                t = cloud._clock
                pts, vel, age = cloud.estimate(t)
                if t < 3.0 or len(pts) == 0 or age > 0.2:
                    return
                r = pts - ob.motion.center(t)
                vt = ob.motion.center_velocity(t) + ob.motion.yaw_rate * np.stack(
                    [-r[:, 1], r[:, 0]], 1
                )
                err.append(np.mean(np.sum((vel - vt) ** 2, axis=1)))
                ref.append(np.mean(np.sum(vt**2, axis=1)))

            _pump_until(link, 10.0, check)
        finally:
            link.close()
    hb = [m for m in got["HEARTBEAT"] if m.get_srcSystem() == 200]
    assert hb, "the obstacle component announces itself"
    assert {m.get_srcComponent() for m in hb} == {mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE}
    assert all(m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER for m in hb)
    assert all(m.autopilot == mavlink.MAV_AUTOPILOT_INVALID for m in hb)
    od = got["OBSTACLE_DISTANCE"]
    assert len(od) > 20
    m = od[-1]
    assert m.frame == mavlink.MAV_FRAME_BODY_FRD and m.increment_f == 5.0
    assert len(m.distances) == 72 and m.sensor_type == mavlink.MAV_DISTANCE_SENSOR_LASER
    d = np.array(m.distances)
    assert np.all(d <= m.max_distance + 1) and np.any(d < m.max_distance)
    assert np.sum(d == m.max_distance + 1) > 36  # most of the circle sees nothing
    # tracked: the rotating square's points and velocities against the truth
    t = cloud.last_data_t
    pts, vel, age = cloud.estimate(t)
    assert age == 0.0 and len(pts) > 3
    assert np.mean(np.abs(ob.true_distance(pts, t)) < 0.25) > 0.8  # 5°: 0.2 m at 2.5 m
    # 72 sectors of 5° give 2-4 returns on the square, at fixed bearings: its velocity
    # is barely observable (measured: RMSE about the true speed, docs/results/sensing.md);
    # the estimates stay finite and bounded
    assert len(err) > 50
    rmse, speed = float(np.sqrt(np.mean(err))), float(np.sqrt(np.mean(ref)))
    print(f"sectors: velocity RMSE {rmse:.3f} m/s, true RMS speed {speed:.3f} m/s")
    assert rmse < 2.0 * speed, (rmse, speed)
    s = cloud.stats()
    assert s["sector_messages"] == len(od) and s["scans"] > 20 and s["no_pose"] <= 2


def test_anonymous_3d_returns_in_body_frd_give_the_cube_and_its_velocity():
    sc = builtin("paper-3d-dynamic")
    (port,) = free_udp_ports(1)
    args = ["--lidar", "n_azimuth=360,n_elevation=32,elevation_deg=-5.0:40.0,rate=10.0",
            "--no-points"]  # fmt: skip
    with SitlProcess("paper-3d-dynamic", speed=2.0, connect=False, api_ports=[port], args=args):
        link = Link(f"udpin:127.0.0.1:{port}")
        try:
            got = _collect(link, {"HEARTBEAT", "OBSTACLE_DISTANCE_3D", "ODOMETRY"})
            # sigma: the tracker's 3 cm (what re-sampled views do to the fit,
            # docs/results/sensing.md), not the lidar's 1 cm: with 1 cm the velocity
            # jitters by 5-7 cm/s per axis and is > 0.15 m/s off in 16 % of the scans
            cloud = CloudObstacles(3, tracker={"sigma": 0.03, "q": 0.5})
            cloud.attach(link, np.zeros(3))
            _pump_until(link, 8.0, lambda: cloud.estimate(cloud._clock))
        finally:
            link.close()
    hb = {m.get_srcComponent() for m in got["HEARTBEAT"] if m.get_srcSystem() == 200}
    assert hb == {mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE, mavlink.MAV_COMP_ID_USER1}
    odo = {m.get_srcComponent() for m in got["ODOMETRY"] if m.get_srcSystem() == 200}
    assert odo == {mavlink.MAV_COMP_ID_USER1}  # body 0 on a user component, not 1
    s = cloud.stats()
    assert s["point_messages"] > 1000 and s["scans"] > 20 and s["ignored"] == 0
    t = cloud.last_data_t
    pts, vel, _ = cloud.estimate(t)
    ob = sc.obstacles[0]
    on = np.abs(ob.true_distance(pts, t)) < 0.1
    assert on.sum() > 8 and on.mean() > 0.8  # the cube, little else (ground removed)
    vt = ob.motion.center_velocity(t)
    # 0.2 m/s: fixed beams on the cube's vertical faces under-read its vertical speed by
    # ~0.1 m/s (docs/results/sensing.md, open in issue 16); 0.152 m/s was measured once
    assert np.linalg.norm(np.mean(vel[on], axis=0) - vt) < 0.2


def test_rangefinders_as_distance_sensor_and_tracked_by_the_commander():
    """A ring of eight single-beam rangefinders (YAW_0..YAW_315) and one looking down
    (PITCH_270) on the real simulator: DISTANCE_SENSOR as PX4 and ArduPilot read it,
    and CloudObstacles putting the readings on the obstacle in the world frame."""
    from sim.sensors import RANGEFINDER_RING

    sc = builtin("paper-2d-dynamic")
    (port,) = free_udp_ports(1)
    # Pencil beams (fov 0): the vehicle stands on the ground (no commander here) with its
    # centre 1.3 cm up, where a 3° cone would reach the ground 0.5 m out.
    args = ["--rangefinders", "rate=20.0,std=0.01,fov_deg=0.0", "--no-points", "--no-poses"]
    with SitlProcess("paper-2d-dynamic", speed=2.0, connect=False, api_ports=[port], args=args):
        link = Link(f"udpin:127.0.0.1:{port}")
        try:
            got = _collect(link, {"HEARTBEAT", "DISTANCE_SENSOR", "OBSTACLE_DISTANCE"})
            # Its horizontal beams run 1.3 cm above the ground, so the ground cut is
            # lowered to 1 cm and does not rise with range (flying, the commander's
            # 15 cm + 2° keeps the ground out).
            cloud = CloudObstacles(2, tracker={"sigma": 0.03, "min_points": 1,
                                               "cluster_distance": 0.35, "yaw_rate": False},
                                   ground_clearance=0.01, ground_tilt_deg=0.0)  # fmt: skip
            cloud.attach(link, np.zeros(3))
            near: list[float] = []
            ob = sc.obstacles[0]

            def check() -> None:
                t = cloud._clock
                pts, _, age = cloud.estimate(t)
                if len(pts) and age < 0.2:
                    near.append(float(np.max(np.abs(ob.true_distance(pts, t)))))

            _pump_until(link, 10.0, check)
        finally:
            link.close()
    hb = {m.get_srcComponent() for m in got["HEARTBEAT"] if m.get_srcSystem() == 200}
    assert hb == {mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE}
    assert not got["OBSTACLE_DISTANCE"]  # no lidar: only the rangefinders
    ds = [m for m in got["DISTANCE_SENSOR"] if m.get_srcSystem() == 200]
    assert len(ds) > 9 * 20  # 9 sensors at 20 Hz for seconds of vehicle time
    assert {m.get_srcComponent() for m in ds} == {mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE}
    assert {(m.id, m.orientation) for m in ds} == set(enumerate(RANGEFINDER_RING))
    for m in ds:
        assert (m.min_distance, m.max_distance) == (10, 800)  # cm (0.1-8 m)
        assert m.type == mavlink.MAV_DISTANCE_SENSOR_LASER and m.covariance == 1  # cm²
        assert m.horizontal_fov == 0.0 and m.vertical_fov == 0.0  # 0: unknown (pencil)
        assert 10 <= m.current_distance <= 801
        assert (m.signal_quality == 100) == (m.current_distance <= 800)
    # one reading of all sensors shares its time
    by_t: dict[int, set[int]] = {}
    for m in ds:
        by_t.setdefault(m.time_boot_ms, set()).add(m.id)
    assert max(len(v) for v in by_t.values()) == len(RANGEFINDER_RING)
    hits = [m for m in ds if m.current_distance <= 800]
    assert 0 < len(hits) < len(ds)  # the square is hit by some beams, most see nothing
    s = cloud.stats()
    assert s["rangefinder_messages"] == len(ds) and s["rangefinder_rejected"] == {}
    assert s["rangefinder_returns"] > 10 and s["scans"] > 20 and s["no_pose"] <= 9
    # the tracked points are on the rotating square (its surface within a few cm plus
    # what the tracker's motion model adds between sparse hits)
    assert len(near) > 20
    assert float(np.median(near)) < 0.1, np.percentile(near, [50, 90, 100])
