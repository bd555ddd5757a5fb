"""``flightvf-demo``: the paper's 3-D dynamic scenario flown end to end, in one command.

    flightvf-demo --out runs/demo

Starts the simulator (``python -m sim.sitl.cli``, headless PyBullet, in lockstep with the
setpoints -- faster than real time and reproducible; ``--free --speed N`` runs it free at
N x real time -- ground truth recorded with ``--truth-dir``) and the commander (``python -m
bridge.cli``) as two processes talking MAVLink 2 over loopback UDP on free ports. The
quadrotor takes off, follows the breathing saddle curve around the bobbing cube for
``--laps`` laps (2), lands, and the run directory gets::

    mission.toml            the mission flown (scenario paper-3d-dynamic)
    commander/              the commander's log: vehicle1.tlog, ticks.csv, events.log, summary.json
    truth/                  the simulator's ground truth: truth.csv, truth.json
    trajectory.png margin.png field.png path_error.png   (``flightvf-commander plot``)
    scene_3d.png            trajectory, curve and cube in 3-D (flightlab.plots)
    top_view.png            the same from above, curve and cube at several times
    safety.png              true distance (simulator), B and ||dF/dt|| over time (flightlab.plots)
    animation.gif           top view and height over time, the cube moving
    vehicle1.tlog           copy of the MAVLink log (both directions)
    summary.json            the figures printed at the end

The summary's safety figures come from the simulator's ground truth, not from what
the commander believed. Exit code: 0 flown, landed and no collision; 1 otherwise.

The bridge never imports ``sim``: both sides run as processes; this module only reads
their files. :func:`path_error` and :func:`read_truth` are shared with the flight tests.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

READY = "FLIGHTVF-SIM READY"
EXIT = "FLIGHTVF-SIM EXIT"

MISSION = """\
# Written by flightvf-demo: the paper's 3-D dynamic scenario, cube observed over MAVLink.
name = "demo-paper-3d-dynamic"
scenario = "{scenario}"
takeoff_altitude = 1.0
laps = {laps}
duration = {duration}
accel_feedforward = true
time_origin = "vehicle"

[obstacles]
source = "mavlink"
use = "poses"
coast_after = 0.3
hold_after = 1.0

[link]
state_timeout = {state_timeout}

[geofence]
min = [-4.0, -4.0, 0.15]
max = [4.0, 4.0, 3.0]
"""


# ---------------------------------------------------------------------------
# Ground truth (files written by the simulator's --truth-dir)
# ---------------------------------------------------------------------------


def read_truth(directory: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(truth.json, truth.csv as {column: array}); ``*_mode`` columns stay text."""
    d = Path(directory)
    summary = json.loads((d / "truth.json").read_text())
    with open(d / "truth.csv", newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    cols: dict[str, np.ndarray] = {}
    for k, name in enumerate(header):
        vals = [r[k] for r in body]
        if name.endswith("_mode"):
            cols[name] = np.array(vals, dtype=object)
        else:
            cols[name] = np.array([float(x) for x in vals])
    return summary, cols


def path_error(curve, t: np.ndarray, P: np.ndarray, coarse: int = 720) -> np.ndarray:
    """min_s ‖p_k − c(s, t_k)‖ for each row: a coarse grid in s, then a fine one around
    the best sample (error below 1e-4 of the curve's length). A 2-D curve uses x, y."""
    n = curve.n
    P = np.asarray(P, dtype=float)[:, :n]
    s0 = np.linspace(0.0, 2.0 * math.pi, coarse, endpoint=False)
    ds = 2.0 * math.pi / coarse
    fine = np.linspace(-ds, ds, 41)
    out = np.empty(len(t))
    for k, (tk, p) in enumerate(zip(t, P)):
        c = curve.value(s0, float(tk))
        j = int(np.argmin(np.sum((c - p) ** 2, axis=1)))
        cf = curve.value(s0[j] + fine, float(tk))
        out[k] = float(np.sqrt(np.min(np.sum((cf - p) ** 2, axis=1))))
    return out


# ---------------------------------------------------------------------------
# Processes
# ---------------------------------------------------------------------------


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
    finally:
        s.close()


def _root() -> Path:
    return Path(__file__).resolve().parents[1]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_root()) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MAVLINK20", "1")
    return env


class _Proc:
    """A child process whose stdout lines are queued by a reader thread."""

    def __init__(self, cmd: list[str], log: Path, merge: bool) -> None:
        self.log = open(log, "w")  # noqa: SIM115 (closed in stop)
        self.merge = merge
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT if merge else self.log,
            text=True,
            env=_env(),
            cwd=_root(),
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if self.merge:
                try:
                    self.log.write(line + "\n")
                    self.log.flush()
                except ValueError:  # closed by stop() while a last line came in
                    pass
            self.all.append(line)
            self.lines.put(line)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        time.sleep(0.05)
        self.log.close()
        return self.proc.returncode


def _last_tick(path: Path) -> dict | None:
    """The last complete row of a growing ticks.csv (cheap: reads the file's tail)."""
    try:
        with open(path, "rb") as f:
            head = f.readline().decode()
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 4096))
            tail = f.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    rows = [ln for ln in tail[:-1] if ln and not ln.startswith("t,")] if len(tail) > 1 else []
    if not rows:
        return None
    return dict(zip(head.strip().split(","), rows[-1].split(",")))


def fly(args, out: Path) -> tuple[int, dict]:
    """Run both processes; returns (commander exit code, info)."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    mission = out / "mission.toml"
    mission.write_text(
        MISSION.format(
            scenario=args.scenario,
            laps=args.laps,
            duration=args.max_duration,
            state_timeout=args.state_timeout,
        )
    )
    port = _free_port()
    truth_dir, log_dir = out / "truth", out / "commander"
    for d in (truth_dir, log_dir):
        if d.exists():
            shutil.rmtree(d)
    sim_cmd = [
        sys.executable, "-m", "sim.sitl.cli", args.scenario, "--speed", str(args.speed),
        "--api-ports", str(port), "--api-local-ports", "0", "--no-gcs",
        "--truth-dir", str(truth_dir), "--watch-pid", str(os.getpid()),
        "--wall-timeout", str(args.wall_timeout), "--no-points",
    ]  # fmt: skip
    if not args.free:
        # One setpoint period per setpoint: reproducible, and as fast as both processes go.
        # After 50 ms wall without a setpoint the world runs free at --speed, so that a
        # pause of the commander never stalls the clock both processes pace on.
        sim_cmd += ["--lockstep", "--lockstep-dt", f"{1.0 / args.rate:g}"]
        sim_cmd += ["--lockstep-timeout", "0.05"]
    sim = _Proc(sim_cmd, out / "sim.log", merge=False)
    cmd = None
    info: dict = {"port": port}
    try:
        deadline = time.monotonic() + 60.0
        while True:
            try:
                line = sim.lines.get(timeout=0.5)
            except queue.Empty:
                line = ""
            if line.startswith(READY):
                break
            if not sim.alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the simulator did not start; see {out / 'sim.log'}")
        cmd = _Proc(
            [sys.executable, "-m", "bridge.cli", str(mission), "--connect",
             f"udpin:127.0.0.1:{port}", "--rate", f"{args.rate:g}", "--log-dir", str(log_dir)],
            out / "commander.log", merge=True,
        )  # fmt: skip
        bar = tqdm(
            total=float(args.laps),
            unit="lap",
            desc="flying",
            disable=args.quiet,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:g} laps {postfix}",
        )
        wall_end = time.monotonic() + args.wall_timeout
        seen = 0
        while cmd.alive() and time.monotonic() < wall_end:
            time.sleep(0.25)
            while seen < len(cmd.all):
                if not args.quiet:
                    bar.write(f"  commander: {cmd.all[seen]}")
                seen += 1
            row = _last_tick(log_dir / "ticks.csv")
            if row is not None:
                try:
                    laps = min(float(row["laps"]), float(args.laps))
                    bar.n = laps
                    bar.set_postfix_str(f"t={float(row['t']):.1f} s  B={float(row['B']):.3f}")
                except (KeyError, ValueError):
                    pass
        while seen < len(cmd.all):
            if not args.quiet:
                bar.write(f"  commander: {cmd.all[seen]}")
            seen += 1
        bar.close()
        rc = cmd.proc.poll()
        if rc is None:
            info["timeout"] = True
            rc = cmd.stop(signal.SIGINT, timeout=30.0)  # lands, then exits
    finally:
        if cmd is not None:
            cmd.stop(signal.SIGKILL)
        sim.stop()
    info["sim_exit"] = next(
        (json.loads(ln[len(EXIT) :]) for ln in sim.all if ln.startswith(EXIT)), None
    )
    return (rc if rc is not None else 1), info


# ---------------------------------------------------------------------------
# Figures and the summary
# ---------------------------------------------------------------------------


def _ticks(log_dir: Path) -> dict[str, np.ndarray]:
    from bridge.plot import read_ticks

    data = read_ticks(log_dir / "ticks.csv")
    return data[min(data)]


def _truth_run(scenario, cols: dict[str, np.ndarray], ticks: dict, t0: float, t1: float):
    """The flight as a flightvf.runner.RunResult (truth positions; B, F from the commander),
    so that flightlab.plots draws it like a kinematic run."""
    from flightvf.runner import RunResult, compute_metrics

    t = cols["t"]
    keep = (t >= t0) & (t <= t1)
    t = t[keep]
    P = np.column_stack([cols["v0_x"], cols["v0_y"], cols["v0_z"]])[keep]
    ids = [ob.id for ob in scenario.obstacles]
    d = np.min([cols[f"{o}_v0_center"][keep] for o in ids], axis=0) if ids else np.full(len(t), 1e9)
    tt = ticks["t"]
    F = np.column_stack([np.interp(t, tt, ticks[k]) for k in ("Fx", "Fy", "Fz")])
    B = np.interp(t, tt, np.nan_to_num(ticks["B"], nan=np.nanmax(ticks["B"])))
    err = path_error(scenario.curve, t, P)
    n = scenario.dimension
    metrics = compute_metrics(t, P[:, :n], F[:, :n], d, B, err, scenario.params.lam)
    series = {"true_distance": d, "B": B, "curve_distance": err}
    run = RunResult(
        scenario=scenario.name, method="safe", dt=float(np.median(np.diff(t))), t=t,
        p=P[:, :n], F=F[:, :n], series=series, metrics=metrics, lam=scenario.params.lam,
    )  # fmt: skip
    return run


def _top_view(scenario, run, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flightlab.plots import obstacle_outline

    fig, ax = plt.subplots(figsize=(6, 5.5))
    times = np.linspace(run.t[0], run.t[-1], 5)
    for i, tc in enumerate(times):
        _, c = scenario.curve.sample(256, tc)
        c = np.vstack([c, c[:1]])
        ax.plot(
            c[:, 0],
            c[:, 1],
            "k--",
            lw=0.8,
            alpha=0.25 + 0.15 * i,
            label="curve" if i == 0 else None,
        )
        for ob in scenario.obstacles:
            for ln in obstacle_outline(ob, tc):
                ax.plot(ln[:, 0], ln[:, 1], color="0.4", lw=0.7, alpha=0.3 + 0.1 * i)
    ax.plot(run.p[:, 0], run.p[:, 1], color="tab:blue", lw=1.2, label="quadrotor (truth)")
    k = int(np.argmin(run.true_distance))
    ax.plot(
        *run.p[k, :2], "x", color="m", ms=8, label=f"min true dist {run.true_distance[k]:.3f} m"
    )
    for ob in scenario.obstacles:
        for ln in obstacle_outline(ob, run.t[k]):
            ax.plot(ln[:, 0], ln[:, 1], color="m", lw=1.0, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{scenario.name}: top view")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _animation(scenario, run, path: Path, frames: int = 60) -> None:
    import imageio.v2 as imageio
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from flightlab.plots import obstacle_outline

    lo = run.p.min(axis=0) - 0.4
    hi = run.p.max(axis=0) + 0.4
    idx = np.linspace(0, len(run.t) - 1, frames).astype(int)
    fig, (ax, az) = plt.subplots(1, 2, figsize=(8, 4), gridspec_kw={"width_ratios": [1.1, 1]})
    images = []
    for k in idx:
        tk = run.t[k]
        ax.clear()
        az.clear()
        _, c = scenario.curve.sample(256, tk)
        c = np.vstack([c, c[:1]])
        ax.plot(c[:, 0], c[:, 1], "k--", lw=0.8)
        for ob in scenario.obstacles:
            for ln in obstacle_outline(ob, tk):
                ax.plot(ln[:, 0], ln[:, 1], color="tab:red", lw=1.0)
        ax.plot(run.p[: k + 1, 0], run.p[: k + 1, 1], color="tab:blue", lw=1.0)
        ax.plot(*run.p[k, :2], "o", color="tab:blue", ms=5)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"t = {tk:5.1f} s   true dist {run.true_distance[k]:.2f} m", fontsize=9)
        az.plot(run.t[: k + 1], run.true_distance[: k + 1], color="tab:green", lw=1.0)
        az.axhline(0.0, color="k", lw=0.6)
        az.set_xlim(run.t[0], run.t[-1])
        az.set_ylim(
            min(-0.02, float(run.true_distance.min())), float(run.true_distance.max()) + 0.1
        )
        az.set_xlabel("t [s]")
        az.set_ylabel("true distance to the cube [m]")
        fig.tight_layout()
        fig.canvas.draw()
        images.append(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    imageio.mimsave(path, images, duration=0.1, loop=0)


def report(
    out: Path, scenario_name: str, rc: int, info: dict, *, gif: bool = True, frames: int = 60
) -> dict:
    """Figures into ``out`` and the summary figures (dict, also written to summary.json)."""
    from bridge.plot import plot_run
    from flightlab.plots import plot_time_series, plot_trajectories
    from flightvf.scenario import builtin, load_scenario

    p = Path(scenario_name)
    scenario = load_scenario(p) if p.suffix == ".toml" else builtin(scenario_name)
    log_dir = out / "commander"
    cs = json.loads((log_dir / "summary.json").read_text())
    truth, cols = read_truth(out / "truth")
    ticks = _ticks(log_dir)
    # Following (and its holds); "land" rows are the safe landing's descent.
    follow = (ticks["mode"] == "follow") | (ticks["mode"] == "hold")
    t0, t1 = float(ticks["t"][follow][0]), float(ticks["t"][follow][-1])
    written = [str(x) for x in plot_run(log_dir, out)]
    run = _truth_run(scenario, cols, ticks, t0, t1)
    written.append(str(plot_trajectories(scenario, {"safe": run}, out / "scene_3d.png")))
    _top_view(scenario, run, out / "top_view.png")
    written.append(str(out / "top_view.png"))
    written.append(str(plot_time_series(scenario.name, {"safe": run}, out / "safety.png")))
    if gif:
        _animation(scenario, run, out / "animation.gif", frames=max(2, frames))
        written.append(str(out / "animation.gif"))
    tlog = log_dir / "vehicle1.tlog"
    if tlog.exists():
        shutil.copyfile(tlog, out / "vehicle1.tlog")
    err = run.curve_distance
    settled = run.t >= t0 + 5.0
    far = run.true_distance > 0.5
    sim_exit = info.get("sim_exit") or {}
    v0 = (sim_exit.get("vehicles") or [{}])[0]
    s = {
        "scenario": scenario.name,
        "commander_exit_code": rc,
        "outcome": cs.get("outcome"),
        "laps": cs.get("laps"),
        "follow_vehicle_s": cs.get("follow_vehicle_s"),
        "follow_wall_s": cs.get("follow_wall_s"),
        "real_time_factor": cs.get("real_time_factor"),
        "setpoint_rate_hz": cs.get("achieved_rate_hz"),
        "setpoint_rate_asked_hz": cs.get("rate_hz"),
        "holds": cs.get("holds"),
        "min_true_distance_m": float(truth["min_center_distance"]),  # "inf" is a str
        "min_true_body_distance_m": float(truth["min_body_distance"]),
        "vehicle_radius_m": truth["vehicle_radius"],
        "collisions": int(truth["collisions"]),
        "path_error_mean_m": float(np.mean(err[settled])) if settled.any() else math.nan,
        "path_error_mean_away_m": float(np.mean(err[settled & far]))
        if (settled & far).any()
        else math.nan,
        "path_error_max_away_m": float(np.max(err[settled & far]))
        if (settled & far).any()
        else math.nan,
        "commander_min_smooth_distance_m": cs.get("min_smooth_distance"),
        "landed_and_disarmed": bool(v0) and not v0.get("armed", True),
        "files": written,
    }
    (out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
    return s


def _print_summary(s: dict, out: Path) -> None:
    def g(k, fmt="{:.3f}"):
        v = s.get(k)
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)

    lines = [
        f"flightvf-demo: {s['scenario']} -> {out}",
        f"  outcome            {s['outcome']} (commander exit {s['commander_exit_code']}), "
        f"{g('laps', '{:.2f}')} laps, landed and disarmed: {s['landed_and_disarmed']}",
        f"  min TRUE distance  {g('min_true_distance_m')} m from the vehicle centre to the cube "
        f"({g('min_true_body_distance_m')} m between the bodies; vehicle radius "
        f"{s['vehicle_radius_m']:g} m)   [simulator ground truth]",
        f"  collisions         {s['collisions']}",
        f"  path error         mean {g('path_error_mean_m')} m after 5 s of following; "
        f"away from the cube (> 0.5 m) mean {g('path_error_mean_away_m')} m, "
        f"max {g('path_error_max_away_m')} m",
        f"  setpoint rate      {g('setpoint_rate_hz', '{:.1f}')} Hz of vehicle time "
        f"(asked {g('setpoint_rate_asked_hz', '{:g}')}), {g('real_time_factor', '{:.1f}')}x "
        f"real time, {s['holds']} holds",
    ]
    print("\n".join(lines))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flightvf-demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/demo", help="run directory (default runs/demo)")
    ap.add_argument("--scenario", default="paper-3d-dynamic", help="scenario name or TOML file")
    ap.add_argument("--laps", type=float, default=2.0, help="laps of the curve (2)")
    ap.add_argument(
        "--free",
        action="store_true",
        help="run the simulator free at --speed instead of in lockstep with the setpoints",
    )
    ap.add_argument("--speed", default="4", help="with --free: simulated/wall time ratio, or 'max'")
    ap.add_argument("--rate", type=float, default=25.0, help="setpoint rate, Hz of vehicle time")
    ap.add_argument("--state-timeout", type=float, default=1.0, help="commander hold after [s]")
    ap.add_argument("--max-duration", type=float, default=60.0, help="vehicle seconds cap")
    ap.add_argument("--wall-timeout", type=float, default=300.0, help="wall seconds cap")
    ap.add_argument("--no-gif", action="store_true", help="skip the animation")
    ap.add_argument("--gif-frames", type=int, default=60, help="animation frames (60)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar or commander output")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.laps > 0 or not args.rate > 0:
        print("--laps and --rate must be > 0", file=sys.stderr)
        return 2
    out = Path(args.out)
    t0 = time.monotonic()
    try:
        rc, info = fly(args, out)
    except (RuntimeError, OSError) as exc:
        print(f"flightvf-demo: {exc}", file=sys.stderr)
        return 1
    if (
        not (out / "commander" / "summary.json").exists()
        or not (out / "truth" / "truth.json").exists()
    ):
        print(f"flightvf-demo: the flight left no logs; see {out}/sim.log, {out}/commander.log",
              file=sys.stderr)  # fmt: skip
        return 1
    if not args.quiet:
        print("writing figures ...", flush=True)
    s = report(out, args.scenario, rc, info, gif=not args.no_gif, frames=args.gif_frames)
    _print_summary(s, out)
    print(f"  wall time          {time.monotonic() - t0:.0f} s; files in {out}/")
    ok = rc == 0 and s["collisions"] == 0 and s["landed_and_disarmed"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
