"""The compiled RK4 step of the kinematic runner (flightvf.run_kernel) against the Python
loop it replaces: the same trajectory and terms bit for bit, its fallback, its cache guard."""

import math

import numpy as np
import pytest

from flightvf import run_kernel, runner
from flightvf.runner import run_kinematic
from flightvf.scenario import loads_scenario

pytestmark = pytest.mark.skipif(not run_kernel.AVAILABLE, reason="needs numba")

SCENARIOS = {
    # 2-D, a static box in the way: avoidance active, Θ < 1 on part of the run
    "static-2d": """
name = "static-2d"
dimension = 2
duration = 3.0
start = [1.0, 0.0]
[curve]
kind = "circle"
radius = 1.0
[[obstacles]]
id = "box"
shape = "box"
size = [0.3, 0.3]
spacing = 0.05
[obstacles.motion]
offset = [0.0, 1.0]
""",
    # 3-D, the paper's dynamic curve, two moving obstacles (a spinning box, a ball)
    "moving-3d": """
name = "moving-3d"
dimension = 3
duration = 2.0
start = [1.0, 0.0, 1.5]
[curve]
kind = "paper-3d-dynamic"
[params]
M = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
[[obstacles]]
id = "box"
shape = "box"
size = [0.4, 0.4, 0.4]
spacing = 0.1
[obstacles.motion]
offset = [0.0, 1.0, 1.0]
amplitude = [0.3, 0.0, 0.0]
omega = [1.0, 0.0, 0.0]
yaw_rate = 0.5
[[obstacles]]
id = "ball"
shape = "sphere"
radius = 0.2
spacing = 0.1
[obstacles.motion]
offset = [-1.0, 0.0, 1.0]
velocity = [0.1, 0.0, 0.0]
""",
}


def python_loop(sc, dt):
    """The runner's Python loop on the same exact samples (a given source is not compiled)."""
    return run_kinematic(sc, "safe", dt=dt, obstacle_source=runner._exact_source(sc, dt))


def assert_same_run(a, b):
    assert a.evaluations == b.evaluations
    for name in ("t", "p", "F"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.series.keys() == b.series.keys()
    for name, col in a.series.items():
        assert np.array_equal(col, b.series[name], equal_nan=True), name
    assert a.metrics == b.metrics


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_compiled_step_flies_the_python_loop_bit_for_bit(name):
    sc = loads_scenario(SCENARIOS[name])
    compiled = run_kinematic(sc, "safe", dt=0.02)
    assert runner._compiled_plan(sc, "safe", sc.params, sc.dimension, 1) is not None
    assert_same_run(compiled, python_loop(sc, 0.02))
    if name == "static-2d":
        assert np.min(compiled.Theta) < 1.0  # the avoidance term was exercised


def test_a_non_finite_stage_point_is_left_to_the_python_step(monkeypatch):
    """BAD_STAGE: the step is redone by rk4_step (which raises as it did); here the
    status is forced on every step, so every state comes from the Python stages."""
    sc = loads_scenario(SCENARIOS["static-2d"])
    real = run_kernel.block

    def refuse(k0, k1, ts, dt, data, s_prev, *rest):
        status, k, s = real(k0, k0 + 1, ts, dt, data, s_prev, *rest)
        if status == run_kernel.OK and k0 < len(ts) - 1:
            return run_kernel.BAD_STAGE, k0, s_prev
        return status, k, s

    monkeypatch.setattr(run_kernel, "block", refuse)
    assert_same_run(run_kinematic(sc, "safe", dt=0.02), python_loop(sc, 0.02))


def test_runs_outside_the_kernels_case_take_the_python_loop():
    sc = loads_scenario(SCENARIOS["static-2d"])
    n = sc.dimension
    assert runner._compiled_plan(sc, "baseline", sc.params, n, 1) is None
    free = loads_scenario(SCENARIOS["static-2d"].split("[[obstacles]]")[0])
    assert runner._compiled_plan(free, "safe", free.params, n, 1) is None
    r = run_kinematic(free, "safe", dt=0.02)
    assert r.metrics["min_true_distance"] == math.inf


def test_stale_cache_is_dropped_when_the_field_kernel_changes(tmp_path):
    module, dependency = tmp_path / "mod.py", tmp_path / "dep.py"
    module.write_text("")
    dependency.write_text("v1")
    cache = tmp_path / "__pycache__"
    assert run_kernel.drop_stale_cache(module, dependency)  # no stamp yet
    (cache / "mod._step-1.py311.nbi").write_text("")
    (cache / "mod._step-1.py311.1.nbc").write_text("")
    (cache / "other._f-1.py311.nbi").write_text("")
    assert not run_kernel.drop_stale_cache(module, dependency)
    assert len(list(cache.glob("mod.*.nb?"))) == 2
    dependency.write_text("v2")
    assert run_kernel.drop_stale_cache(module, dependency)
    assert [p.name for p in cache.glob("*.nb?")] == ["other._f-1.py311.nbi"]


def test_block_sources_alive_together_keep_their_own_samples():
    """Sources sharing a caller's buffers reuse the block arrays of sources that are gone,
    never of one still alive: two interleaved sources each return their own time's samples."""
    sc = loads_scenario(SCENARIOS["moving-3d"])
    buffers = runner.RunBuffers()
    a, b = runner._exact_source(sc, 0.02, buffers), runner._exact_source(sc, 0.02, buffers)
    pa = a(0.0, None)[0].copy()
    pb = b(1.0, None)[0].copy()
    assert not np.array_equal(pa, pb)
    assert np.array_equal(a(0.0, None)[0], pa) and np.array_equal(b(1.0, None)[0], pb)
    assert np.array_equal(pa, sc.sample_obstacles(0.0)[0])
    kept = len(buffers)
    del a
    assert len(buffers) == kept + 4  # its two pairs, for the next source
    c = runner._exact_source(sc, 0.02, buffers)
    assert np.array_equal(c(1.0, None)[0], pb) and np.array_equal(b(1.0, None)[0], pb)
    assert len(buffers) == kept  # taken at c's first fill


def test_a_run_without_buffers_keeps_nothing_for_the_next():
    """No pool in flightvf: a run given no buffers allocates its own and leaves no state."""
    sc = loads_scenario(SCENARIOS["moving-3d"])
    assert not hasattr(runner, "_BLOCKS")
    buffers = runner.RunBuffers()
    run_kinematic(sc, "safe", dt=0.02)
    assert len(buffers) == 0
    run_kinematic(sc, "safe", dt=0.02, buffers=buffers)
    assert len(buffers) == 2  # the compiled run's pair, back for the next run


@pytest.mark.parametrize("method", ["safe", "baseline"])  # compiled run; exact source
def test_runs_sharing_buffers_give_the_rows_of_fresh_runs(method):
    """Run after run on one caller's buffers (as a campaign worker flies them), each run
    equals a fresh run bit for bit, also when the next run's blocks are of another size."""
    scs = [loads_scenario(SCENARIOS[n]) for n in ("moving-3d", "static-2d", "moving-3d")]
    buffers = runner.RunBuffers()
    shared = [run_kinematic(sc, method, dt=0.02, buffers=buffers) for sc in scs]
    assert len(buffers) > 0
    for sc, run in zip(scs, shared):
        assert_same_run(run, run_kinematic(sc, method, dt=0.02))
