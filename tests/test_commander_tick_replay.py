"""The commander's tick on recorded inputs gives the setpoints it gave before it was sped up.

``bench/bench_commander.py``'s tick without the network: point observations of a moving
sphere through the MAVLink obstacle source's tracker (30 Hz frames, 50 Hz ticks, so some
ticks reuse the last estimate and some follow a new frame), the estimate with its
covariance, and FieldController.compute with the vehicle margin, for a vehicle that flies
past the obstacle (margin active, feed-forward on and off). The outputs were recorded
with the code before the speed-up of issue 17 (``tests/data/commander_ticks.npz``);
compiled kernels may round differently from the numpy they replace, hence a tolerance
far below anything a vehicle flies (1e-9 relative) but far above rounding.

Rewrite the record (only for a deliberate change of behaviour):
``python tests/test_commander_tick_replay.py --write``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bridge.connection import mavlink
from bridge.controller import FieldController
from bridge.mission import loads_mission
from bridge.obstacles import POINT_COMPONENT, MavlinkObstacles
from flightvf.frames import enu_to_ned

RECORD = Path(__file__).parent / "data" / "commander_ticks.npz"
COLUMNS = (
    "vx", "vy", "vz", "ax", "ay", "az", "has_accel", "margin", "approach_speed",
    "uncertainty", "obstacle_speed", "B", "Theta", "s_star", "n_points",
)  # fmt: skip


class _NoLink:
    point_gate = None
    drop_points = False

    def on(self, mtype, h) -> None:
        pass

    def on_obstacle_point(self, h) -> None:
        pass


def _sphere(n: int, radius: float) -> np.ndarray:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5**0.5) * k
    d = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    return radius * d


def run_ticks(ticks: int = 240, n_points: int = 150) -> np.ndarray:
    """One row of COLUMNS per tick."""
    mission = loads_mission(
        'scenario = "paper-3d-dynamic"\n[obstacles]\nsource = "mavlink"\n', "replay.toml"
    )
    ctl = FieldController(mission)
    obs = MavlinkObstacles(3, [], tracker={"sigma": 0.01, "q": 1.0}, use="points")
    obs.attach(_NoLink(), np.zeros(3))
    body = _sphere(n_points, 0.25)
    rng = np.random.default_rng(17)

    def frame(t: float) -> None:
        c = np.array([0.9, 0.1 * np.sin(t), 1.0 + 0.4 * np.sin(t / 2)])
        ned = enu_to_ned(body + c + rng.normal(scale=0.01, size=body.shape))
        ms = int(round(t * 1e3))
        for i, (x, y, z) in enumerate(ned.tolist()):
            obs._point_tuple((200, POINT_COMPONENT, ms, i, mavlink.MAV_FRAME_LOCAL_NED, x, y, z), 0)
        obs.flush()

    rows = []
    t, next_frame = 0.0, 0.0
    for k in range(ticks):
        if t >= next_frame - 1e-12:
            frame(t)
            next_frame += 1.0 / 30.0
        # A vehicle on a circle of radius 1.9 that passes within reach of the obstacle.
        ang = 2 * np.pi * k / ticks
        pos = np.array([1.9 * np.cos(ang) - 0.5, 1.9 * np.sin(ang), 1.0])
        vel = 1.9 * 2 * np.pi / (ticks * 0.02) * np.array([-np.sin(ang), np.cos(ang), 0.0])
        pts, v, _age = obs.estimate(t)
        out = ctl.compute(t, pos, pts, v, vel, 0.004, obs.position_cov)
        assert out.error is None, out.error
        a = out.accel if out.accel is not None else np.zeros(3)
        ft = out.terms
        rows.append(
            [*out.velocity, *a, out.accel is not None, out.margin, out.approach_speed,
             out.uncertainty, out.obstacle_speed, ft.B, ft.Theta, ft.s_star, len(pts)]
        )  # fmt: skip
        t += 0.02
    return np.array(rows, dtype=float)


def test_tick_outputs_equal_the_record_of_the_code_before():
    want = np.load(RECORD)["rows"]
    got = run_ticks()
    assert got.shape == want.shape
    # The record covers what it is meant to: margins, feed-forward both ways, the blend.
    assert want[:, COLUMNS.index("margin")].max() > 0.0
    assert 0 < want[:, COLUMNS.index("has_accel")].sum() < len(want)
    assert want[:, COLUMNS.index("Theta")].min() < 1.0
    assert want[:, COLUMNS.index("uncertainty")].max() > 0.0
    for j, name in enumerate(COLUMNS):
        np.testing.assert_allclose(got[:, j], want[:, j], rtol=1e-9, atol=1e-12, err_msg=name)


if __name__ == "__main__":
    if "--write" in sys.argv:
        np.savez_compressed(RECORD, rows=run_ticks(), columns=np.array(COLUMNS))
        print(f"wrote {RECORD}")
