"""Campaigns: determinism across orders and backends, replay from a scenario file,
resume after an interruption, and a deliberately unsafe family that must show up."""

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from flightlab.campaign.backends import run_local, run_serial
from flightlab.campaign.cli import main, run_campaign
from flightlab.campaign.execute import execute_run, fly_kinematic
from flightlab.campaign.report import summarize
from flightlab.campaign.sampling import sample_run, write_scenario
from flightlab.campaign.spec import load_campaign, parse_campaign
from flightlab.campaign.store import COLUMNS, NONDETERMINISTIC, ResultStore, load_results

TINY = load_campaign("tiny").with_overrides(runs=6)
RUNS_INTERRUPTED = 200


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return a == b


def assert_rows_equal(rows_a, rows_b):
    a = {r["index"]: r for r in rows_a}
    b = {r["index"]: r for r in rows_b}
    assert a.keys() == b.keys()
    for i in a:
        for k in a[i]:
            if k in NONDETERMINISTIC:
                continue
            assert _same(a[i][k], b[i][k]), (i, k, a[i][k], b[i][k])


@pytest.fixture(scope="module")
def serial_rows():
    rows = list(run_serial(TINY, range(TINY.runs)))
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    return rows


def test_runs_sharing_a_workers_buffers_give_the_rows_of_fresh_runs():
    """A campaign worker lends one RunBuffers to run after run (paper-family: 2-D and 3-D,
    1-3 obstacles, so blocks of several sizes); each row equals a fresh run's."""
    from flightvf.runner import RunBuffers

    spec = load_campaign("paper-family")
    buffers = RunBuffers()
    shared = [execute_run(spec, i, buffers=buffers) for i in range(8)]
    assert len(buffers) > 0  # the runs did hand their blocks on
    assert all(r["status"] == "ok" for r in shared), [r["error"] for r in shared]
    assert_rows_equal(shared, [execute_run(spec, i) for i in range(8)])


def test_run_is_a_function_of_seed_and_index_only():
    alone = sample_run(TINY, 4)
    for i in (5, 0, 3):
        sample_run(TINY, i)
    assert sample_run(TINY, 4) == alone
    # Another seed draws another run; a larger run count does not change run 4.
    assert sample_run(TINY.with_overrides(seed=TINY.seed + 1), 4).scenario != alone.scenario
    assert sample_run(TINY.with_overrides(runs=1000), 4) == alone


def test_local_pool_matches_serial_in_any_order(serial_rows):
    order = [5, 2, 0, 4, 1, 3]
    pooled = list(run_local(TINY, order, workers=2))
    assert sorted(r["index"] for r in pooled) == list(range(TINY.runs))
    assert_rows_equal(pooled, serial_rows)
    # Each row has every stored column (nothing silently missing).
    assert set(COLUMNS) <= set(pooled[0])


def test_exported_scenario_replays_the_same_run(tmp_path, serial_rows):
    from flightvf.runner import run_kinematic
    from flightvf.scenario import load_scenario

    sample = sample_run(TINY, 3)
    path = tmp_path / "run-3.toml"
    write_scenario(sample, path)
    scenario = load_scenario(path)
    result = run_kinematic(scenario, method=sample.method, dt=sample.dt)
    row = serial_rows[3]
    assert result.metrics["min_true_distance"] == row["min_true_distance"]
    assert result.metrics["min_B"] == row["min_B"]
    assert np.array_equal(result.p[0], np.asarray(sample.scenario["start"]))
    # The CLI replays it alone and finds the stored row again.
    assert main(["export", "tiny", "--index", "3", "-o", str(tmp_path / "cli.toml")]) == 0
    assert (tmp_path / "cli.toml").read_text().split("\n\n", 1)[1] == path.read_text().split(
        "\n\n", 1
    )[1]


def test_store_resumes_without_redoing_runs(tmp_path, serial_rows):
    out = tmp_path / "c"
    with ResultStore(out, TINY) as store:
        store.append(serial_rows[:2])
    # A torn last line (killed mid-write) is cut off and that run done again.
    with open(out / "results.csv", "a") as fh:
        fh.write("2,ok,,kinematic,sa")
    store = ResultStore(out, TINY)
    assert store.done == {0, 1}
    assert store.pending(TINY.runs) == [2, 3, 4, 5]
    s = run_campaign(TINY, out, backend="serial", progress=False, report=False)
    assert s["new_runs"] == 4 and s["runs"] == TINY.runs
    df = load_results(out)
    assert list(df["index"]) == list(range(TINY.runs))
    for r in serial_rows:
        stored = df[df["index"] == r["index"]].iloc[0]
        for k in ("min_true_distance", "min_B", "margin", "psi_T_max", "path_error"):
            assert stored[k] == r[k]
    # Nothing left: running again does no work. Another campaign in the same place is refused.
    assert run_campaign(TINY, out, backend="serial", progress=False, report=False)["new_runs"] == 0
    from flightlab.campaign.store import StoreError

    with pytest.raises(StoreError, match="another campaign"):
        ResultStore(out, TINY.with_overrides(seed=99))


def test_cli_interrupted_then_resumed(tmp_path, serial_rows):
    """A real interruption (SIGINT to the `campaign` process) keeps the stored runs."""
    out = tmp_path / "int"
    spec_file = tmp_path / "tiny.toml"
    # Enough runs that the signal lands mid-campaign: 12 used to be, until the compiled
    # runner (~17 ms a run) finished them between the third row and the signal.
    spec_file.write_text(TINY.with_overrides(runs=RUNS_INTERRUPTED).to_toml())
    # The local pool (2 workers): the interruption has to stop the workers too.
    cmd = [
        sys.executable,
        "-m",
        "flightlab.campaign.cli",
        "run",
        str(spec_file),
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        csv = out / "results.csv"
        while time.monotonic() < deadline:
            if csv.exists() and csv.read_text().count("\n") >= 4:  # header + 3 rows
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    done = len(load_results(out))
    assert 3 <= done < RUNS_INTERRUPTED
    spec_all = load_campaign(spec_file)
    s = run_campaign(spec_all, out, backend="serial", progress=False, report=False)
    assert s["new_runs"] == RUNS_INTERRUPTED - done and s["runs"] == RUNS_INTERRUPTED
    df = load_results(out)
    for r in serial_rows:  # the first runs agree with an uninterrupted run
        assert df[df["index"] == r["index"]].iloc[0]["min_true_distance"] == r["min_true_distance"]


def test_noisy_sensor_is_deterministic_and_changes_what_the_field_sees():
    noisy = parse_campaign(
        dict(TINY.raw, runs=2, sensor={"noise": 0.02, "velocity_noise": 0.05, "dropout": 0.3})
    )
    a = [execute_run(noisy, i) for i in range(2)]
    b = [execute_run(noisy, i) for i in reversed(range(2))]
    assert_rows_equal(a, b)
    # The scenario draw does not depend on the sensor model...
    assert sample_run(noisy, 1).scenario == sample_run(TINY, 1).scenario
    # ...but the flight does.
    clean = execute_run(TINY, 1)
    assert a[1]["status"] == "ok" and a[1]["min_B"] != clean["min_B"]
    row, result = fly_kinematic(sample_run(noisy, 1), return_result=True)
    assert row["min_B"] == a[1]["min_B"]


def test_unsafe_family_is_detected_and_reported_apart(tmp_path):
    spec = load_campaign("unsafe-fast-obstacles").with_overrides(runs=16)
    out = tmp_path / "unsafe"
    s = run_campaign(spec, out, workers=2, progress=False, parquet=True)
    df = load_results(out)
    import pandas as pd

    pq = pd.read_parquet(out / "results.parquet")
    assert list(pq.columns) == COLUMNS and pq["margin"].tolist() == df["margin"].tolist()
    assert s["errors"] == 0 and s["completed"] == 16
    fast = df[df["assumption3_declared"] == "beyond"]
    assert len(fast) >= 3 and (fast["speed_ratio"] > 1.0).all()
    # Obstacles outrunning a speed-limited robot do get through, and it is counted ...
    assert s["broke"]["lambda_violations"] >= 1
    assert s["broke"]["lambda_violations"] == int(
        df[df["assumption_broken"]]["lambda_violation"].sum()
    )
    assert s["broke"]["upper95"] > s["broke"]["lambda_violations"] / s["broke"]["runs"]
    # ... while the runs that kept Assumption 3 keep λ (Theorem 1).
    assert s["kept"]["runs"] >= 3 and s["kept"]["lambda_violations"] == 0
    report = (out / "report.md").read_text()
    assert "## Worst" in report and "broke Assumption 3" in report
    worst = df[df["assumption_broken"]].sort_values("margin").iloc[0]
    assert f"--index {int(worst['index'])}" in report
    assert (out / "worst" / f"run-{int(worst['index'])}.toml").exists()
    assert (out / "margins.png").stat().st_size > 1000
    assert summarize(df)["broke"]["collisions"] == int(df["collision"].sum())


def test_cli_validate_and_bad_file(tmp_path, capsys):
    assert main(["validate", "tiny", "--draw", "2"]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[obstacles]\nspeed = [2.0, 1.0]\n')
    assert main(["validate", str(bad)]) == 2
    assert "obstacles.speed" in capsys.readouterr().err


def test_ray_backend_matches_local_pool(serial_rows):
    ray = pytest.importorskip("ray")
    from flightlab.campaign.backends import run_ray

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rows = list(run_ray(TINY, [3, 1, 5, 0, 2, 4], address=None, chunk=2))
        assert ray.is_initialized()  # run_ray leaves an instance it did not start alone
    finally:
        ray.shutdown()
    pooled = list(run_local(TINY, range(TINY.runs), workers=2))
    assert_rows_equal(rows, pooled)
    assert_rows_equal(rows, serial_rows)


def test_sitl_mode_is_deterministic_and_flies_the_field():
    pytest.importorskip("pybullet")
    spec = load_campaign("sitl-small").with_overrides(runs=2)
    spec = parse_campaign(dict(spec.raw, duration=3.0))
    a = list(run_serial(spec, [0, 1]))
    b = list(run_local(spec, [1, 0], workers=2))
    assert all(r["status"] == "ok" for r in a), [r["error"] for r in a]
    assert_rows_equal(a, b)
    for r in a:
        assert r["mode"] == "sitl" and r["steps"] > 100
        # The quadrotor actually moved at about the commanded speed v_r.
        assert 0.3 * r["v_r"] < r["max_speed"] < 3.0 * r["v_r"]
        assert math.isfinite(r["body_min_distance"])
        assert r["body_min_distance"] < r["min_true_distance"]  # the body is not a point


def test_team_runs_keep_their_separation_and_replay():
    spec = load_campaign("team-opposite").with_overrides(runs=3)
    spec = parse_campaign(dict(spec.raw, duration=4.0))
    rows = list(run_local(spec, [2, 0, 1], workers=2))
    again = [execute_run(spec, i) for i in range(3)]
    assert_rows_equal(rows, again)
    rho = spec.dists["team"]["rho"].values[0]
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert r["agents"] >= 2
        assert r["lam"] == pytest.approx(rho / math.sqrt(2.0), rel=1e-9)
        # Theorem 1 in configuration space: every pair keeps rho, obstacles keep λ.
        assert r["min_agent_distance"] >= rho
        assert not r["lambda_violation"]
    text = sample_run(spec, 0).scenario
    assert text["params"]["lam"] == pytest.approx(rho / math.sqrt(2.0), rel=1e-9)


def test_resume_refuses_results_of_other_code(tmp_path, serial_rows):
    import json

    from flightlab.campaign.store import StoreError

    out = tmp_path / "code"
    with ResultStore(out, TINY) as store:
        store.append(serial_rows[:1])
    meta = json.loads((out / "meta.json").read_text())
    meta["code"] = "0" * 16  # as if the field code had changed since
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="other code"):
        ResultStore(out, TINY)
    store = ResultStore(out, TINY, allow_code_change=True)
    assert store.done == {0}
    assert json.loads((out / "meta.json").read_text())["code_history"] == ["0" * 16]


def test_sensor_model_noise_and_stale_points():
    from flightlab.campaign.sensor import NoisySensor

    scenario = sample_run(TINY, 0)
    from flightlab.campaign.execute import build_scenario

    sc = build_scenario(scenario)
    n = sc.dimension
    exact = NoisySensor(
        sc.obstacles,
        n,
        np.random.default_rng(0),
        {"noise": 0.0, "velocity_noise": 0.0, "dropout": 0.0, "rate": 50.0},
    )
    truth, vtruth = sc.sample_obstacles(0.2)
    pts, vel = exact(0.2)
    assert np.allclose(pts, truth, atol=1e-12) and np.allclose(vel, vtruth, atol=1e-12)
    # Everything missed after the first tick: points are extrapolated from t = 0.
    blind = NoisySensor(
        sc.obstacles,
        n,
        np.random.default_rng(0),
        {"noise": 0.0, "velocity_noise": 0.0, "dropout": 1.0, "rate": 50.0},
    )
    p0, v0 = sc.sample_obstacles(0.0)
    for k in range(25):
        blind(k / 50.0)
    pts, vel = blind(0.5)
    assert np.allclose(pts, p0 + 0.5 * v0) and np.allclose(vel, v0)
    assert blind.dropped == len(p0) * 25
    # Noise has the requested size.
    noisy = NoisySensor(
        sc.obstacles,
        n,
        np.random.default_rng(1),
        {"noise": 0.01, "velocity_noise": 0.0, "dropout": 0.0, "rate": 50.0},
    )
    err = np.concatenate([noisy(k / 50.0)[0] - sc.sample_obstacles(k / 50.0)[0] for k in range(40)])
    assert 0.008 < err.std() < 0.012


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    for n in needles:
        assert n in err[0], err[0]
    return err[0]


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["run", "tiny", "--workers", "0"], ["--workers", ">= 1", "got 0"]),
        (["run", "tiny", "--workers", "-1"], ["--workers", "got -1"]),
        (["run", "tiny", "--runs", "0"], ["--runs"]),
        (["run", "tiny", "--seed", "-3"], ["--seed"]),
        (["run", "tiny", "--ray-address", "127.0.0.1:1"], ["--ray-address", "cannot connect"]),
        (["run", "tiny", "--ray-address", "bogus:thing"], ["--ray-address", "host:port"]),
        (["replay", "tiny", "--index", "-1"], ["--index", "tiny.toml", "got -1"]),
        (["replay", "tiny", "--index", "100000"], ["--index", "< "]),
        (["export", "tiny", "--index", "-1", "-o", "x.toml"], ["--index"]),
        (["report", "/nonexistent"], ["/nonexistent", "no such directory"]),
        (["validate", "tiny", "--draw", "-1"], ["--draw"]),
    ],
)
def test_cli_bad_options_are_one_line_exit_2(argv, needles, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    t0 = time.monotonic()
    assert main(argv) == 2
    assert time.monotonic() - t0 < 10.0  # fails fast (a dead Ray address too)
    _one_line_error(capsys, *needles)
    assert not (tmp_path / "runs").exists()  # nothing written for a bad command line


def test_cli_validate_bounds_sizes_and_names_the_file(tmp_path, capsys):
    bad = tmp_path / "big.toml"
    bad.write_text('name = "x"\n[obstacles]\ncount = 1000000\n')
    t0 = time.monotonic()
    assert main(["validate", str(bad)]) == 2
    assert time.monotonic() - t0 < 10.0
    _one_line_error(capsys, f"{bad}:3: obstacles.count", "<= 32")
    bad.write_text('name = "x"\n[obstacles]\nspacing = 1e-5\n')
    assert main(["validate", str(bad)]) == 2
    _one_line_error(capsys, f"{bad}:3: obstacles.spacing", "too fine")


def test_cli_report_of_a_directory_without_results(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    _one_line_error(capsys, str(tmp_path), "campaign.toml")


def test_cli_run_where_every_run_errors_fails_and_names_the_file(tmp_path, capsys):
    bad = tmp_path / "allerr.toml"
    bad.write_text(
        'name = "allerr"\nruns = 2\nmode = "sitl"\nduration = 1.0\n'
        '[sitl]\nairframe = "no-such-frame"\n'
    )
    rc = main(["run", str(bad), "--out", str(tmp_path / "out"), "--workers", "1", "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert f"{bad}: run 0: " in err and "no-such-frame" in err
    assert "every one of the 2 new runs failed" in err


def test_cli_export_to_an_unwritable_path_is_one_line(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["export", "tiny", "--index", "0", "-o", str(tmp_path / "f" / "x.toml")]) == 2
    _one_line_error(capsys, str(tmp_path / "f"))
