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
