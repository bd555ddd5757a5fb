"""``flightvf-demo``: the paper's 3-D dynamic scenario flown end to end, in one command.

    flightvf-demo --out runs/demo

Starts the simulator (``python -m sim.sitl.cli``, headless PyBullet, ground truth recorded
with ``--truth-dir``) and the commander (``python -m bridge.cli``) as two processes
(``flightlab.processes``) talking MAVLink 2 over loopback UDP on free ports.

The simulator runs in **lockstep** with the setpoints by default: one setpoint period per
setpoint, faster than real time, reproducible, and -- what matters for a safety figure --
never faster than the commander can follow. ``--free --speed N`` runs it free at N x real
time instead (a commander that falls behind then shows in the figures; the output says
which clock was used and warns about missed ticks). The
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
the commander believed, measured to the scenario's obstacle (named in the report). Exit
code: 0 flown, landed and no collision; 1 otherwise; 2 a bad option or scenario file (one
line naming it). ``--scenario`` and ``--out`` paths are relative to the directory the
demo is started in. On a terminal the commander's lines scroll above one live status
line; with stdout not a terminal there is no status line.

The bridge never imports ``sim``: both sides run as processes; this module only reads
their files (:func:`path_error` and :func:`read_truth` live in ``flightlab.flights``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np

from flightlab.flights import (
    LOCKSTEP_OFFBOARD_TIMEOUT,
    LOCKSTEP_TIMEOUT,
    path_error,
    read_truth,
)
from flightlab.processes import CommanderProcess, SitlError, SitlProcess, absolute, free_udp_ports
from flightvf.scenario import Scenario

__all__ = ["main", "path_error", "read_truth", "report", "resolve_scenario"]

AIRFRAME = "cf2x"  # what flightvf-sim flies by default

MISSION = """\
# Written by flightvf-demo: the scenario flown, its obstacles observed over MAVLink.
name = "demo-{name}"
scenario = {scenario}
takeoff_altitude = 1.0
laps = {laps}
duration = {duration}
accel_feedforward = true
time_origin = "vehicle"
margin = "{margin}"
{params}
# The simulated vehicle's identified response (sim/airframes/{airframe}.toml [response]):
# the commander sizes its vehicle margin from it (flightvf.vehicle_model).
[response]
lag = {lag}
accel = {accel}
speed_max = {speed_max}
radius = {radius}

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
# Arguments
# ---------------------------------------------------------------------------


class UsageError(ValueError):
    """A bad option: one line on stderr naming it, exit 2."""


def resolve_scenario(text: str) -> tuple[str, Scenario]:
    """(what the simulator and the mission are given, the loaded scenario).

    A file (``*.toml``, or any existing path) is relative to the caller's directory, as a
    shell user expects, and handed on as an absolute path (the children run elsewhere);
    anything else is a shipped scenario's name.
    """
    from flightvf.scenario import ScenarioError, builtin, load_scenario

    looks_like_file = text.endswith(".toml") or os.sep in text or Path(text).exists()
    try:
        if looks_like_file:
            path = absolute(text)
            return str(path), load_scenario(path)
        return text, builtin(text)
    except ScenarioError as exc:
        shown = str(exc).replace(str(absolute(text)), text, 1)  # the path as it was typed
        raise UsageError(f"--scenario: {shown}") from None


def _finite(option: str, value: float, lo: float = 0.0, hi: float | None = None) -> None:
    ok = math.isfinite(value) and value > lo and (hi is None or value <= hi)
    if not ok:
        rng = f"in ({lo:g}, {hi:g}]" if hi is not None else f"> {lo:g}"
        raise UsageError(f"{option}: must be a finite number {rng}, got {value!r}")


def _speed(text: str) -> str:
    if text == "max":
        return text
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"--speed: must be a number > 0 or 'max', got {text!r}") from None
    _finite("--speed", v)
    return f"{v:g}"


def check_args(args: argparse.Namespace) -> None:
    """Every option checked before anything starts (UsageError names the option)."""
    _finite("--laps", args.laps)
    _finite("--rate", args.rate, hi=1000.0)
    if args.v_r is not None:
        _finite("--v-r", args.v_r, hi=20.0)
    _finite("--state-timeout", args.state_timeout)
    _finite("--max-duration", args.max_duration)
    _finite("--wall-timeout", args.wall_timeout)
    args.speed = _speed(str(args.speed))
    if args.gif_frames < 2:
        raise UsageError(f"--gif-frames: must be >= 2, got {args.gif_frames}")
    out = absolute(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {args.out} exists and is not a directory")


def make_out(args: argparse.Namespace) -> Path:
    """The run directory, created (absolute: the children run in the project root)."""
    out = absolute(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out: cannot create {args.out}: {exc.strerror}") from None
    return out


def obstacle_phrase(scenario: Scenario) -> str:
    """How the report names what the distance is measured to (``the box 'cube'``)."""
    obs = scenario.obstacles
    if not obs:
        return "no obstacle"
    if len(obs) == 1:
        return f"the {_shape_name(obs[0])} {obs[0].id!r}"
    return f"the nearest of {len(obs)} obstacles ({', '.join(repr(o.id) for o in obs)})"


def _shape_name(ob) -> str:
    return type(ob.shape).__name__.lower()


def clock_phrase(args: argparse.Namespace) -> str:
    """How the simulator's clock runs, said in the demo's output."""
    if args.free:
        return (
            f"free-running at {args.speed}x real time (--free): if the commander cannot "
            f"keep {args.rate:g} Hz, the simulator switches to lockstep and says so"
        )
    return (
        f"lockstep: the simulator advances {1.0 / args.rate:g} s per setpoint, so the "
        "figures do not depend on the machine's load (--free to run it free)"
    )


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


class _Terminal:
    """The demo's terminal: log lines scroll above one live status line (tqdm); with
    stdout not a terminal (a pipe, a CI log) there is no status line, only the log lines."""

    def __init__(self, laps: float, quiet: bool) -> None:
        from tqdm import tqdm

        self.quiet = quiet
        self.live = not quiet and sys.stdout.isatty()
        self._tqdm = tqdm
        self.bar = tqdm(
            total=float(laps),
            unit="lap",
            desc="flying",
            file=sys.stdout,
            disable=not self.live,
            leave=False,
            dynamic_ncols=True,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:g} laps {postfix}",
        )

    def line(self, text: str) -> None:
        if self.quiet:
            return
        if self.live:
            self._tqdm.write(text, file=sys.stdout)  # clears the status line, redraws it
        else:
            print(text, flush=True)

    def status(self, laps: float, text: str) -> None:
        if self.live:
            self.bar.n = laps
            self.bar.set_postfix_str(text)

    def close(self) -> None:
        self.bar.close()


def mission_text(args: argparse.Namespace, scenario_ref: str, scenario: Scenario) -> str:
    """The mission the demo flies; ``scenario_ref`` is a name or an absolute path, so the
    file reads the same from any directory."""
    from sim.airframes import load_airframe

    resp = load_airframe(AIRFRAME).vehicle_response(scenario.dimension)
    return MISSION.format(
        name=scenario.name,
        scenario=json.dumps(scenario_ref),  # a TOML basic string
        laps=args.laps,
        duration=args.max_duration,
        state_timeout=args.state_timeout,
        margin=args.margin,
        params="" if args.v_r is None else f"\n[params]\nv_r = {args.v_r!r}\n",
        airframe=AIRFRAME,
        lag=resp.lag,
        accel=resp.accel,
        speed_max=resp.speed_max,
        radius=resp.radius,
    )


def fly(
    args: argparse.Namespace, out: Path, scenario_ref: str, scenario: Scenario
) -> tuple[int, dict]:
    """Run both processes; returns (commander exit code, info). ``out`` is absolute."""
    out.mkdir(parents=True, exist_ok=True)
    mission = out / "mission.toml"
    mission.write_text(mission_text(args, scenario_ref, scenario))
    port = free_udp_ports(1)[0]
    truth_dir, log_dir = out / "truth", out / "commander"
    for d in (truth_dir, log_dir):
        if d.exists():
            shutil.rmtree(d)
    sim_args = ["--truth-dir", str(truth_dir), "--no-points"]
    speed = args.speed
    if not args.free:
        # One setpoint period per setpoint: reproducible, and as fast as both processes go.
        # In OFFBOARD strictly (the world waits for the commander, up to 3 s wall, then
        # PX4's failsafe); before it, after 50 ms wall without a setpoint the world runs
        # free at real time, so that the take-off and the proof-of-life stream, which the
        # commander paces partly on the vehicle clock, never stall.
        sim_args += ["--lockstep", "--lockstep-dt", f"{1.0 / args.rate:g}"]
        sim_args += ["--lockstep-timeout", f"{LOCKSTEP_TIMEOUT:g}"]
        sim_args += ["--lockstep-offboard-timeout", f"{LOCKSTEP_OFFBOARD_TIMEOUT:g}"]
        speed = "1"
    else:
        # Free-running: the simulator is told the rate and switches to lockstep when the
        # commander cannot keep it (the summary says so): a simulator faster than its
        # commander must not quietly change what the safety figures measure.
        sim_args += ["--setpoint-rate", f"{args.rate:g}"]
    sim = SitlProcess(
        scenario_ref,
        speed=speed,
        rates={},
        connect=False,
        api_ports=[port],
        args=sim_args,
        ready_timeout=60.0,
        wall_timeout=args.wall_timeout,
        log_path=out / "sim.log",
    )
    cmd = None
    info: dict = {"port": port}
    term = _Terminal(args.laps, args.quiet)
    try:
        try:
            sim.start()
        except SitlError:
            raise RuntimeError(
                f"the simulator did not start: {sim.reason()} (log: {out / 'sim.log'})"
            ) from None
        cmd = CommanderProcess(mission, port, log_dir, args.rate, log_path=out / "commander.log")
        wall_end = time.monotonic() + args.wall_timeout
        seen = 0
        while cmd.alive() and time.monotonic() < wall_end:
            time.sleep(0.25)
            while seen < len(cmd.lines):
                term.line(f"  commander: {cmd.lines[seen]}")
                seen += 1
            row = _last_tick(log_dir / "ticks.csv")
            if row is not None:
                try:
                    laps = min(float(row["laps"]), float(args.laps))
                    term.status(laps, f"t={float(row['t']):.1f} s  B={float(row['B']):.3f}")
                except (KeyError, ValueError):
                    pass
        rc = cmd.returncode
        if rc is None:
            info["timeout"] = True
            rc = cmd.stop(signal.SIGINT, timeout=30.0)  # lands, then exits
        cmd.wait(2.0)
        while seen < len(cmd.lines):
            term.line(f"  commander: {cmd.lines[seen]}")
            seen += 1
    finally:
        term.close()
        if cmd is not None:
            cmd.kill()
        sim.stop()
    info["sim_exit"] = sim.exit_stats
    return (rc if rc is not None else 1), info


# ---------------------------------------------------------------------------
# Figures and the summary
# ---------------------------------------------------------------------------


def _followed(log_dir: Path) -> bool:
    """Did the commander log a tick of following (or its holds)?"""
    from bridge.plot import read_ticks

    if not (log_dir / "ticks.csv").exists():
        return False
    data = read_ticks(log_dir / "ticks.csv")
    if not data:
        return False
    ticks = data[min(data)]
    return bool(np.any((ticks["mode"] == "follow") | (ticks["mode"] == "hold")))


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
    what = obstacle_phrase(scenario).removeprefix("the ")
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
        az.set_ylabel(f"true distance to {what} [m]", fontsize=8)
        fig.tight_layout()
        fig.canvas.draw()
        images.append(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    imageio.mimsave(path, images, duration=0.1, loop=0)


def report(
    out: Path,
    scenario: str | Scenario,
    rc: int,
    info: dict,
    *,
    gif: bool = True,
    frames: int = 60,
) -> dict:
    """Figures into ``out`` and the summary figures (dict, also written to summary.json).
    ``scenario``: the flown scenario, or its name / file as ``--scenario`` takes it."""
    from bridge.plot import plot_run
    from flightlab.plots import plot_time_series, plot_trajectories

    if not isinstance(scenario, Scenario):
        scenario = resolve_scenario(scenario)[1]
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
        "obstacle": obstacle_phrase(scenario),
        "clock": info.get("clock", "lockstep"),
        "commander_exit_code": rc,
        "outcome": cs.get("outcome"),
        "laps": cs.get("laps"),
        "follow_vehicle_s": cs.get("follow_vehicle_s"),
        "follow_wall_s": cs.get("follow_wall_s"),
        "real_time_factor": cs.get("real_time_factor"),
        "setpoint_rate_hz": cs.get("achieved_rate_hz"),
        "setpoint_rate_asked_hz": cs.get("rate_hz"),
        "holds": cs.get("holds"),
        "missed_ticks": cs.get("missed_ticks"),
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
        # How the simulator's clock ran: lockstep stalls (the world waited for the
        # commander) and, free-running, whether the guard switched to lockstep.
        "simulator_lockstep": sim_exit.get("lockstep"),
        "simulator_guard": (sim_exit.get("pacing") or {}).get("guard"),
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
        f"  min TRUE distance  {g('min_true_distance_m')} m from the vehicle centre to "
        f"{s['obstacle']} "
        f"({g('min_true_body_distance_m')} m between the bodies; vehicle radius "
        f"{s['vehicle_radius_m']:g} m)   [simulator ground truth]",
        f"  collisions         {s['collisions']}",
        f"  path error         mean {g('path_error_mean_m')} m after 5 s of following; "
        f"away from obstacles (> 0.5 m) mean {g('path_error_mean_away_m')} m, "
        f"max {g('path_error_max_away_m')} m",
        f"  setpoint rate      {g('setpoint_rate_hz', '{:.1f}')} Hz of vehicle time "
        f"(asked {g('setpoint_rate_asked_hz', '{:g}')}), {g('real_time_factor', '{:.1f}')}x "
        f"real time, {s['holds']} holds",
        f"  simulator clock    {s['clock']}",
    ]
    lock, guard = s.get("simulator_lockstep") or {}, s.get("simulator_guard")
    if guard:
        lines.append(
            f"  note               the commander reached {guard['achieved_hz']:g} Hz of "
            f"{guard['asked_hz']:g} asked at {guard['speed']} real time: the simulator "
            f"switched to lockstep at t = {guard['switched_to_lockstep_t']:g} s"
        )
    if lock.get("strict_steps"):
        lines.append(
            f"  lockstep stalls    {lock['stalls']} waits for the commander over "
            f"{LOCKSTEP_TIMEOUT * 1e3:g} ms ({lock['stall_wall_s']:.2f} s wall in all, "
            f"longest {lock['max_wait_s']:.2f} s), {lock['fallbacks']} fallbacks to free running"
        )
    if s.get("missed_ticks"):
        why = (
            "they are ticks its clock estimate skipped; the world waited for every setpoint"
            if s["clock"] == "lockstep" or guard
            else "the free-running simulator ran faster than it could follow (lockstep, "
            "the default, waits for it)"
        )
        lines.append(f"  note               the commander missed {s['missed_ticks']} ticks: {why}")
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
    ap.add_argument(
        "--speed",
        default="4",
        help="with --free: simulated/wall time ratio, or 'max' (lockstep runs real time "
        "while the commander pauses)",
    )
    ap.add_argument("--rate", type=float, default=25.0, help="setpoint rate, Hz of vehicle time")
    ap.add_argument("--v-r", type=float, default=None, help="the field's speed v_r, m/s")
    ap.add_argument(
        "--margin",
        choices=("approach", "worst", "none"),
        default="approach",
        help="the vehicle margin (flightvf.vehicle_model); none: the paper's field as is",
    )
    ap.add_argument("--state-timeout", type=float, default=1.0, help="commander hold after [s]")
    ap.add_argument("--max-duration", type=float, default=60.0, help="vehicle seconds cap")
    ap.add_argument("--wall-timeout", type=float, default=300.0, help="wall seconds cap")
    ap.add_argument("--no-gif", action="store_true", help="skip the animation")
    ap.add_argument("--gif-frames", type=int, default=60, help="animation frames (60)")
    ap.add_argument("--quiet", action="store_true", help="no status line or commander output")
    return ap


def _last_line(path: Path) -> str | None:
    try:
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return None
    return lines[-1].strip() if lines else None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_args(args)
        scenario_ref, scenario = resolve_scenario(args.scenario)
        out = make_out(args)  # last: nothing is written for a bad command line
    except UsageError as exc:
        print(f"flightvf-demo: {exc}", file=sys.stderr)
        return 2
    shown_out = Path(args.out)
    info_clock = clock_phrase(args)
    if not args.quiet:
        print(
            f"flightvf-demo: {scenario.name}, {args.laps:g} laps around "
            f"{obstacle_phrase(scenario)} -> {shown_out}/\n  simulator clock: {info_clock}",
            flush=True,
        )
    t0 = time.monotonic()
    try:
        rc, info = fly(args, out, scenario_ref, scenario)
    except (RuntimeError, OSError) as exc:
        print(f"flightvf-demo: {exc}", file=sys.stderr)
        return 1
    info["clock"] = "free-running" if args.free else "lockstep"
    if args.free:
        info["clock"] += f" at {args.speed}x real time"
    if (
        not (out / "commander" / "summary.json").exists()
        or not (out / "truth" / "truth.json").exists()
    ):
        why = _last_line(out / "commander.log") or _last_line(out / "sim.log") or "no output"
        print(
            f"flightvf-demo: the flight left no logs (commander exit {rc}): {why} "
            f"(logs: {shown_out}/commander.log, {shown_out}/sim.log)",
            file=sys.stderr,
        )
        return 1
    if not _followed(out / "commander"):
        # No figures without a flight: say what the commander said (it ended before it
        # ever followed the field, e.g. OFFBOARD refused after a failsafe).
        why = _last_line(out / "commander.log") or "no output"
        print(
            f"flightvf-demo: the commander never followed the field (exit {rc}): {why} "
            f"(logs: {shown_out}/commander.log, {shown_out}/sim.log)",
            file=sys.stderr,
        )
        return 1
    if not args.quiet:
        print("writing figures ...", flush=True)
    s = report(out, scenario, rc, info, gif=not args.no_gif, frames=args.gif_frames)
    _print_summary(s, shown_out)
    print(f"  wall time          {time.monotonic() - t0:.0f} s; files in {shown_out}/")
    ok = rc == 0 and s["collisions"] == 0 and s["landed_and_disarmed"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
