"""Motion-capture samples share one evaluation of each obstacle's motion per step."""

import numpy as np

from sim.world import World


def test_vehicles_sample_the_same_obstacle_pose_each_into_its_own_arrays():
    w = World("paper-2d-dynamic", n_vehicles=2, airborne=True, seed=1)
    try:
        w.step(12)
        a, b = (w.obstacle_observations(i).poses for i in range(2))
        assert len(a) == len(b) > 0
        ob = w.obstacles.items[0]
        for pa, pb in zip(a, b):
            pos, _ = ob.pose(pa.t)
            vel, omega = ob.velocity(pa.t)
            assert pa.position.tolist() == pb.position.tolist() == list(pos)
            assert pa.velocity.tolist() == pb.velocity.tolist() == vel.tolist()
            assert pa.angular_velocity.tolist() == omega.tolist()
            assert not np.shares_memory(pa.velocity, pb.velocity)
            pa.velocity[0] += 1.0  # a reader may change its copy
            assert pb.velocity.tolist() == vel.tolist()
    finally:
        w.close()


def test_a_yaw_quaternion_times_identity_is_the_shortcut_bit_for_bit():
    import math
    import struct

    from sim.obstacles import _IDENTITY, _quat_mul, _yaw_only

    def bits(q):
        return struct.pack("4d", *q)

    rng = np.random.default_rng(0)
    halves = [0.0, -0.0, math.pi, -math.pi, 1e-300, -1e-300, *rng.normal(0, 50, 2000)]
    for h in halves:
        q = (0.0, 0.0, math.sin(h), math.cos(h))
        assert bits(_yaw_only(q)) == bits(_quat_mul(q, _IDENTITY)), h


def test_sensors_sample_in_the_steps_their_periods_divide_when_the_world_skips_the_others():
    from sim.sensors import ObstacleSensing

    cfg = ObstacleSensing(pose_rate=48.0, point_rate=20.0)  # every 5th and 12th step
    w = World("paper-2d-dynamic", airborne=True, seed=1, obstacle_sensing=cfg)
    try:
        s = w._sensors[0]
        assert s.periods == (5, 12)
        w.step(7)
        w.step(18)
        assert s._k == w.n_steps == 25
        obs = w.obstacle_observations(0)
        assert [round(p.t / w.dt) for p in obs.poses] == [5, 10, 15, 20, 25]
        assert [round(p.t / w.dt) for p in obs.points] == [12, 24]
    finally:
        w.close()


def _observations(scenario, draws: bool, **world_kw) -> list:
    """Every observation of a flight, as exact bytes; ``draws``: the sensors draw their
    noise even where it is zero (VehicleSensors._noise_free off)."""
    w = World(scenario, n_vehicles=2, airborne=True, seed=3, **world_kw)
    out: list = []
    try:
        for s in w._sensors:
            if draws:
                s._noise_free = False
        for k in range(60):
            for i, v in enumerate(w.vehicles):
                v.set_velocity_setpoint([0.4 * np.cos(0.3 * k + i), 0.3, 0.05 * np.sin(k)])
            w.step(7)
            for i in range(2):
                obs = w.obstacle_observations(i)
                for p in obs.poses:
                    out.append((i, p.t, p.body_index, p.obstacle_id, p.position.tobytes(),
                                p.quat_xyzw.tobytes(), p.velocity.tobytes(),
                                p.angular_velocity.tobytes()))  # fmt: skip
                for p in obs.points:
                    out.append((i, p.t, p.ids.tobytes(), p.positions.tobytes()))
                for scan in obs.lidar:
                    out.append((i, scan.t, scan.hits.tobytes(), scan.points_body.tobytes()))
        return out
    finally:
        w.close()


def test_noise_free_sensors_skip_their_draws_and_observe_the_same_bytes():
    """Zero noise and dropout and no range sensor: the sensors' generator feeds nothing
    (each draw is multiplied by 0 or compared with 0), so they skip it; every pose and
    point scan is the same bytes as with the draws."""
    from sim.sensors import ObstacleSensing

    ranged = {"obstacle_sensing": ObstacleSensing(point_range=1.5)}
    for scenario, kw in (("paper-3d-dynamic", {}), ("paper-2d-dynamic", {}),
                         ("paper-3d-dynamic", ranged)):  # fmt: skip
        fast = _observations(scenario, False, **kw)
        assert len(fast) > 100
        assert fast == _observations(scenario, True, **kw)


def test_sensors_with_noise_or_a_range_sensor_draw_as_before():
    from sim.sensors import LidarConfig, ObstacleSensing

    for kw in (
        {"obstacle_sensing": ObstacleSensing(point_std=0.01)},
        {"obstacle_sensing": ObstacleSensing(pose_dropout=0.1)},
        {"lidar": LidarConfig(n_azimuth=90, n_elevation=1, std=0.01)},
    ):
        w = World("paper-3d-dynamic", airborne=True, seed=3, **kw)
        try:
            assert not w._sensors[0]._noise_free, kw
        finally:
            w.close()
        assert _observations("paper-3d-dynamic", False, **kw) == _observations(
            "paper-3d-dynamic", True, **kw
        )
