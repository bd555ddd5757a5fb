"""The paper's simulations, shortened: the safe field keeps the true distance >= λ.

Durations are cut to cover each scenario's first obstacle encounter (2-D static:
the L-shape at t ≈ 2.5 s; 2-D dynamic: the square at t ≈ 9.5 s; 3-D dynamic: the
cube at t ≈ 4 s and 13 s), at dt = 0.01 s, to keep the suite fast. The full runs
are `flightvf-reproduce` (docs/results/paper.md).
"""

import json

import pytest

from flightlab.reproduce import main, reproduce
from flightvf.scenario import builtin

SHORT = {"paper-2d-static": 4.0, "paper-2d-dynamic": 11.0, "paper-3d-dynamic": 14.0}


@pytest.mark.parametrize("name", sorted(SHORT))
def test_safe_field_keeps_lambda_on_paper_scenarios(name):
    sc = builtin(name)
    res = reproduce([sc], ["safe"], dt=0.01, duration=SHORT[name])[name]["safe"]
    m = res.metrics
    assert m["min_true_distance"] >= sc.params.lam, m
    assert m["time_below_lambda"] == 0.0 and m["collisions"] == 0
    assert m["min_B"] >= 0.0
    # It did meet the obstacle: the barrier came within the blending band.
    assert m["min_B"] < sc.params.B_in0
    assert m["max_dFdt"] < 20.0


def test_cli_writes_table_figures_and_the_baseline_is_rougher(tmp_path, capsys):
    out = tmp_path / "rep"
    figs = tmp_path / "figs"
    args = ["--out", str(out), "--scenarios", "paper-2d-static", "--duration", "4", "--dt", "0.01"]
    rc = main([*args, "--doc-figures", str(figs)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| paper-2d-static | safe |" in printed and "| paper-2d-static | baseline |" in printed
    assert (out / "results.md").read_text().strip() in printed
    for suffix in ("trajectories", "series"):
        png = out / f"paper-2d-static-{suffix}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
        small = figs / f"paper_2d_static_{suffix}.png"
        assert 0 < small.stat().st_size < png.stat().st_size
    data = json.loads((out / "metrics.json").read_text())["paper-2d-static"]
    # The paper's contrast: the baseline's field jumps (large ‖dF/dt‖), the safe one does not,
    # and the baseline comes closer to the obstacle.
    assert data["baseline"]["max_dFdt"] > 5 * data["safe"]["max_dFdt"]
    assert data["baseline"]["min_true_distance"] < data["safe"]["min_true_distance"]


def test_cli_rejects_unknown_scenario(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--scenarios", "nope", "--no-plots"]) == 2
    assert "no builtin scenario" in capsys.readouterr().err
    args = ["--out", str(tmp_path), "--scenarios", "paper-2d-static", "--no-plots"]
    assert main([*args, "--duration", "0.1", "--set", "h=0"]) == 2
    assert "parameter 'h'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--set", "hh=0.1"])


def test_param_override_changes_the_run():
    sc = builtin("paper-2d-static")
    runs = [
        reproduce([sc], ["safe"], dt=0.02, duration=4.0, param_overrides={"h": h})
        for h in (0.1, 0.5)
    ]
    d = [r["paper-2d-static"]["safe"].metrics["min_true_distance"] for r in runs]
    # Larger h, smaller D^h (Lemma 1: D^h >= D_O N^-h): the robot keeps farther away.
    assert d[1] > d[0] + 0.05
