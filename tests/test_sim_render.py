"""Headless pictures: TinyRenderer frames, PNG, GIF, trajectory plot."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np

from sim.render import Camera, Recorder, plot_trajectory, render_frame, save_png
from sim.world import World


def test_frame_shows_the_obstacle_and_png_round_trips(tmp_path):
    w = World("paper-3d-dynamic", airborne=True, positions=[(0.0, 0.0, 1.0)])
    cam = Camera(target=(0.5, 0.0, 1.0), distance=2.5, width=96, height=72)
    frame = render_frame(w, cam)
    assert frame.shape == (72, 96, 3) and frame.dtype == np.uint8
    # The orange cube is in view: some pixels are strongly red-dominant.
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    assert np.count_nonzero((r - b > 80) & (r > 150)) > 20
    path = save_png(frame, tmp_path / "f.png")
    assert np.array_equal(iio.imread(path)[..., :3], frame)


def test_recorder_makes_a_gif_and_a_trajectory_plot(tmp_path):
    w = World("paper-2d-dynamic", airborne=True)
    w.vehicles[0].set_velocity_setpoint([0.5, 0.0, 0.0])
    rec = Recorder(w, fps=10, camera=Camera(width=64, height=48))
    rec.run(0.5)
    assert len(rec.frames) == 6  # t = 0.1 k for k = 0..5 (first one after the first step)
    gif = rec.save(tmp_path / "run.gif")
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == 6
    traj = rec.trajectory
    assert traj["p"].shape == (120, 1, 3)
    assert traj["p"][-1, 0, 0] > traj["p"][0, 0, 0]
    png = plot_trajectory(traj, tmp_path / "traj.png", w.scenario, title="test")
    assert iio.imread(png).shape[0] > 100


def test_trails_are_drawn_where_the_vehicle_went():
    w = World(airborne=True, positions=[(0.0, 0.0, 1.0)])
    cam = Camera(target=(0.0, 0.0, 1.0), distance=3.0, pitch=-89.0, width=80, height=60)
    plain = render_frame(w, cam)
    line = np.column_stack([np.linspace(-0.5, 0.5, 50), np.zeros(50), np.ones(50)])
    drawn = render_frame(w, cam, trails=[line])
    red = (drawn[..., 0] > 200) & (drawn[..., 1] < 60) & (drawn[..., 2] < 60)
    assert np.count_nonzero(red & np.any(drawn != plain, axis=2)) >= 20
    rows, cols = np.nonzero(red)
    # a 1 m line seen from 3 m spans a good part of the 60 px high view
    assert max(cols.max() - cols.min(), rows.max() - rows.min()) >= 15
