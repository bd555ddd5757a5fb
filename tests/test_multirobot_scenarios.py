"""The reproduced multi-robot runs keep every pair ≥ ρ apart.

Durations are shortened from 30 s to 5 s to fit the test budget; every
scenario has its first encounters (pairs closing to ~0.26 m) within 3 s, and
the full 30 s runs are in docs/results/multirobot.md.
"""

import numpy as np
import pytest

from flightlab.reproduce_multirobot import LIMITATIONS, PARAMS, SCENARIOS, build, main, run
from flightvf.multirobot import pairwise_distances
from flightvf.runner import integrate
from flightvf.safe_field import safe_field

SHORT = 5.0


@pytest.mark.parametrize("name", sorted(SCENARIOS) + sorted(LIMITATIONS))
def test_no_pair_ever_closer_than_rho(name):
    setup = build(name)
    r = run(setup, duration=SHORT)
    m = r.metrics
    rho, lam = setup.system.rho, setup.system.lam
    assert r.t[-1] == pytest.approx(SHORT)
    assert m["min_pair_distance"] >= rho
    assert np.all(r.pair_distance >= rho)
    assert m["min_B"] >= 0.0
    if setup.system.walls:
        assert m["min_wall_distance"] >= lam
        assert m["min_wall_distance"] < 2.0 * lam  # the walls were active
    assert np.all(np.isfinite(r.F))
    if name in SCENARIOS:
        # A real test: agents do come close, avoidance holds them off, and nobody is stuck.
        assert m["min_pair_distance"] < 2.0 * rho
        assert m["mean_speed_last10s"] > 0.1


@pytest.mark.parametrize("name", ["fig4-k3", "walls-k4"])
def test_tight_gains_bring_pairs_near_rho_but_never_below(name):
    """B_in = 0.001, B_in0 = 0.01 m²: avoidance starts late, the barrier alone keeps ρ."""
    setup = build(name, PARAMS.replace(B_in=0.001, B_in0=0.01))
    r = run(setup, duration=SHORT)
    assert setup.system.rho <= r.metrics["min_pair_distance"] < 1.25 * setup.system.rho
    assert r.metrics["min_B"] >= 0.0
    if setup.system.walls:
        assert r.metrics["min_wall_distance"] >= setup.system.lam


def test_without_the_forbidden_set_the_same_agents_collide():
    setup = build("fig4-k2")
    system = setup.system
    space = system.space

    def curve_only(t, p):
        empty = np.zeros((0, space.n))
        return safe_field(p, t, system.curve, empty, empty, system.params)

    _, P = integrate(curve_only, space.stack(setup.start), 0.0, 4.0, 0.01)
    assert pairwise_distances(space.unstack(P)).min() < setup.system.rho


def test_main_writes_the_figures_and_table(tmp_path, capsys):
    args = ["--duration", "1.0", "--out", str(tmp_path), "--scenario", "fig4-k2"]
    assert main(args + ["--scenario", "walls-k4"]) == 0
    assert (tmp_path / "multirobot_fig4.png").stat().st_size > 10_000  # k=2 only here
    assert (tmp_path / "multirobot_walls.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "| fig4-k2 | 2 |" in out and "| walls-k4 | 4 |" in out
