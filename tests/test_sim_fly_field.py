"""The vector field flown in process by the simulated Crazyflie: the safe field keeps
its distance from a fast crossing ball; the baseline, flown the same way, is hit."""

from __future__ import annotations

import numpy as np

from flightlab.fly import fly_field
from flightvf.scenario import builtin


def test_safe_field_flown_by_the_quadrotor_keeps_clear_and_follows_the_circle():
    sc = builtin("crossing-fast")
    res, w, _ = fly_field(sc, method="safe", duration=25.0)
    m = res.metrics
    assert m["collisions"] == 0
    assert m["min_center_distance"] > sc.params.lam
    assert m["min_body_distance"] > 0.0
    assert m["path_error_last10s"] < 0.15
    # flown at the circle's height; the measured series are consistent
    assert np.all(np.abs(res.p[50:, 2] - 1.0) < 0.1)
    period = round(w.dt**-1 / 50.0) * w.dt  # the field rate in whole physics steps
    assert np.allclose(np.diff(res.t), period)
    assert abs(res.t[-1] + period - 25.0) < period
    w.close()


def test_baseline_flown_the_same_way_is_hit_by_the_ball():
    res, w, _ = fly_field(builtin("crossing-fast"), method="baseline", duration=25.0)
    assert res.metrics["collisions"] >= 1
    assert res.metrics["min_body_distance"] < 0.0
    assert w.safety.events[0].other == "ball"
    w.close()


def test_command_line_writes_the_plot_and_the_animation(tmp_path, capsys):
    from flightlab.fly import main

    png, gif = tmp_path / "p.png", tmp_path / "a.gif"
    rc = main(
        ["paper-2d-static", "--duration", "1.0", "--plot", str(png), "--kinematic"]
        + ["--gif", str(gif), "--fps", "4"]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "collisions: 0" in out and "min_center_distance" in out
    assert png.stat().st_size > 10_000 and gif.stat().st_size > 1_000
