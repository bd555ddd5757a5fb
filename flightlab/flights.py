"""Flights with the real simulator and the real commander as two processes, judged by the
simulator's ground truth: used by the tests (``tests/flight_harness.py``), the
benchmarks (``bench/bench_flight.py``) and, for the truth files, the demo.

Usage::

    from flightlab.flights import fly

    res = fly(tmp_path, "paper-2d-static", MISSION_TOML, lockstep=True)
    assert res.rc == 0, res.text
    assert res.truth["collisions"] == 0        # the simulator's ground truth
    t, err = res.path_error()                  # true distance to c(s, t) per truth row

What :func:`fly` does, every time the same way:

- picks free loopback ports (one per vehicle), starts ``python -m bridge.cli`` listening
  on them, then ``python -m sim.sitl.cli`` through :class:`flightlab.processes.SitlProcess`
  with ``--truth-dir`` (sim/sitl/truth.py) sending to them. The mission text may name the
  ports as ``{port0}``, ``{port1}``, ... (multi-vehicle missions give each its connect
  string);
- ``lockstep=True``: the simulator advances one setpoint period per setpoint
  (reproducible, as fast as both processes go), strictly while the vehicle is in
  OFFBOARD: a commander that pauses finds the world where it left it (up to
  ``LOCKSTEP_OFFBOARD_TIMEOUT`` wall seconds, then PX4's offboard-loss failsafe); the
  simulator's stalls are in ``FlightResult.lockstep``. Otherwise it runs at ``speed``,
  and ``guard=True`` has it switch to lockstep when the commander cannot keep ``rate``
  (``FlightResult.guard``);
- ``proxy=dict(...)`` with ``proxy_factory``: a UDP relay between each vehicle and the
  commander (the tests pass their fault-injecting ``UdpProxy``);
- ``during(flight)`` runs while both processes are up (inject faults there);
- waits with timeouts and always stops both processes (commander: SIGKILL if still
  running; simulator: SIGTERM, then SIGKILL), even when an assertion fails;
- returns a :class:`FlightResult` with the commander's exit code, output, summary.json,
  ticks.csv, and the simulator's truth.json / truth.csv and EXIT counters.
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightlab.processes import CommanderProcess, SitlProcess, free_udp_ports

DEFAULT_SPEED = 4.0
DEFAULT_RATE = 25.0  # setpoints per vehicle second
# Outside OFFBOARD (pre-arm, take-off, the proof-of-life stream) a lockstep world runs
# free after this much wall time without a setpoint: the commander paces those streams
# partly on the vehicle clock, which a lockstep world only moves on setpoints.
LOCKSTEP_TIMEOUT = 0.05
# In OFFBOARD it waits this long (wall) for the next setpoint: a stalled commander
# (GC, the shared machine) must not let the world fly on with its setpoint held; a
# dead one still gets PX4's failsafe, this much later in wall time.
LOCKSTEP_OFFBOARD_TIMEOUT = 3.0
LOCKSTEP_STRICT = "offboard"  # or "armed": strict from arming (sim --lockstep-strict)

# A flight of a shipped scenario, its obstacles observed over MAVLink (the table of
# docs/results/flight.md; tests/test_flight_scenarios.py and bench/bench_flight.py).
SCENARIO_MISSION = """
scenario = "{scenario}"
takeoff_altitude = 1.0
duration = {duration}
method = "{method}"
accel_feedforward = true
[obstacles]
source = "mavlink"
use = "poses"
[link]
state_timeout = 1.0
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


@dataclass
class Flight:
    """The live processes, handed to ``during``."""

    sitl: SitlProcess
    commander: CommanderProcess
    proxies: list[Any]  # the UDP relays (proxy_factory objects)
    sim_ports: list[int]
    cmd_ports: list[int]


@dataclass
class FlightResult:
    rc: int | None
    lines: list[str]
    log_dir: Path
    truth_dir: Path
    summary: dict
    ticks: list[dict]
    truth: dict
    truth_cols: dict[str, np.ndarray]
    sim_stats: dict | None
    scenario: object
    proxy_stats: list = field(default_factory=list)

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    @property
    def lockstep(self) -> dict:
        """The simulator's lockstep counters (ticks, stalls, their wall time, fallbacks)."""
        return (self.sim_stats or {}).get("lockstep", {})

    @property
    def guard(self) -> dict | None:
        """Set when the free-running guard switched the simulator to lockstep."""
        return ((self.sim_stats or {}).get("pacing") or {}).get("guard")

    def follow_rows(self, vehicle: int | None = None) -> list[dict]:
        return [
            r
            for r in self.ticks
            if r["mode"] == "follow" and (vehicle is None or int(float(r["vehicle"])) == vehicle)
        ]

    def follow_window(self) -> tuple[float, float]:
        """First and last vehicle time the commander followed the field."""
        ts = [float(r["t"]) for r in self.ticks if r["mode"] in ("follow", "hold")]
        return (min(ts), max(ts)) if ts else (math.nan, math.nan)

    def path_error(self, i: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(t, true distance of vehicle i to the curve c(., t)) for every truth row."""
        c = self.truth_cols
        t = c["t"]
        P = np.column_stack([c[f"v{i}_x"], c[f"v{i}_y"], c[f"v{i}_z"]])
        return t, path_error(self.scenario.curve, t, P)

    def in_window(self, t0: float, t1: float) -> np.ndarray:
        t = self.truth_cols["t"]
        return (t >= t0) & (t <= t1)

    def follow_safety(self, i: int = 0) -> dict:
        """Ground truth while the commander followed the field (its guarantee), vehicle i:
        collisions, and the minimum centre / body distance over every obstacle (the
        per-step minimum when it fell in the window, else the truth rows' minimum).
        ``landing_collisions``: contacts after the follow window (the safe landing's
        offboard descent, ticks ``mode = land``, and the flight stack's NAV_LAND / LAND
        below the handover height)."""
        t0, t1 = self.follow_window()
        t1 += 0.1  # the last setpoint is flown for one more period
        ev = [e for e in self.truth["collision_events"] if e["vehicle"] == i]
        inside = [e for e in ev if t0 <= e["t"] <= t1]
        after = [e for e in ev if e["t"] > t1]
        keep = self.in_window(t0, t1)
        c = self.truth_cols
        out = {"collisions": len(inside), "events": inside, "landing_collisions": len(after)}
        for kind in ("center", "body"):
            cols = [k for k in c if k.endswith(f"_v{i}_{kind}")]
            rows_min = min((float(np.min(c[k][keep])) for k in cols), default=math.inf)
            best = rows_min
            for ob in self.truth["vehicles"][i]["obstacles"].values():
                d = float(ob[f"min_{kind}_distance"])
                tm = float(ob.get("min_center_distance_t", "nan"))
                if kind == "center" and t0 <= tm <= t1:
                    best = min(best, d)
            out[f"min_{kind}"] = best
        return out


def truth_min(truth: dict, key: str) -> float:
    """A truth.json minimum as a float ('inf' strings included)."""
    return float(truth[key])


def fly(
    tmp_path: Path,
    scenario: str,
    mission: str,
    *,
    vehicles: int = 1,
    speed: float | str | None = None,
    rate: float = DEFAULT_RATE,
    sim_args: list[str] | tuple[str, ...] = (),
    cmd_args: list[str] | tuple[str, ...] = (),
    proxy: dict | None = None,
    proxy_factory: Callable[..., Any] | None = None,
    lockstep: bool = False,
    guard: bool = False,
    during=None,
    timeout: float = 90.0,
    name: str = "flight",
) -> FlightResult:
    """Fly ``mission`` (TOML text, ``{portN}`` placeholders allowed) against ``scenario``.

    ``proxy``: keyword arguments of ``proxy_factory(sim_port, commander_port, **proxy)``,
    a context manager relaying UDP between each vehicle and the commander (the tests'
    fault-injecting ``tests.udp_proxy.UdpProxy``) with a ``stats`` attribute.

    ``guard`` (free-running only): the simulator is told ``rate`` and switches to
    lockstep when the setpoints come slower than 80 % of it. Off by default because the
    fault flights lose setpoints on purpose (link outage, packet loss), which the guard
    cannot tell from a commander that falls behind.
    """
    from flightvf.scenario import builtin, load_scenario

    base = Path(tmp_path) / name
    base.mkdir(parents=True, exist_ok=True)
    log_dir, truth_dir = base / "commander", base / "truth"
    sim_ports = free_udp_ports(vehicles)
    cmd_ports = free_udp_ports(vehicles) if proxy is not None else list(sim_ports)
    ports = {f"port{i}": p for i, p in enumerate(cmd_ports)}
    mission_path = base / "mission.toml"
    mission_path.write_text(textwrap.dedent(mission).lstrip().format(**ports))
    sc_path = Path(scenario)
    sc = load_scenario(sc_path) if sc_path.suffix == ".toml" else builtin(scenario)
    if speed is None:
        # Lockstep: the speed only applies before the commander streams (and in its
        # pauses); real time there keeps the vehicle clock at follow start small and
        # about the same from run to run (moving obstacles are met at the same phase).
        speed = 1.0 if lockstep else DEFAULT_SPEED
    args = list(sim_args) + ["--truth-dir", str(truth_dir), "--truth-period", "0.02"]
    if lockstep:
        # Before OFFBOARD run free (at ``speed``) after 50 ms wall without a setpoint: the
        # commander's proof-of-life stream is paced on the vehicle clock, which a lockstep
        # world only moves on setpoints (a stall of > 0.5 s vehicle time makes PX4 refuse
        # OFFBOARD; see docs/results/flight.md). In OFFBOARD: strict (see the constants).
        args += ["--lockstep", "--lockstep-dt", f"{1.0 / rate:g}"]
        args += ["--lockstep-timeout", f"{LOCKSTEP_TIMEOUT:g}"]
        args += ["--lockstep-offboard-timeout", f"{LOCKSTEP_OFFBOARD_TIMEOUT:g}"]
        args += ["--lockstep-strict", LOCKSTEP_STRICT]
    elif guard:
        args += ["--setpoint-rate", f"{rate:g}"]
    rc = None
    cmd = None
    with ExitStack() as stack:
        proxies = []
        if proxy is not None and proxy_factory is None:
            raise ValueError("proxy= needs a proxy_factory (e.g. tests.udp_proxy.UdpProxy)")
        for sp, cp in zip(sim_ports, cmd_ports):
            if proxy is None:
                break
            proxies.append(stack.enter_context(proxy_factory(sp, cp, **proxy)))
        # The commander first: it binds its port(s) and imports while the simulator starts.
        cmd = CommanderProcess(
            mission_path, cmd_ports[0], log_dir, rate, *cmd_args, log_path=base / "commander.log"
        )
        stack.callback(cmd.kill)
        sitl = SitlProcess(
            scenario,
            vehicles=vehicles,
            speed=speed,
            connect=False,
            api_ports=sim_ports,
            args=args,
            wall_timeout=timeout + 60.0,
            log_path=base / "sim.log",
        )
        stack.enter_context(sitl)
        if during is not None:
            during(Flight(sitl, cmd, proxies, sim_ports, cmd_ports))
        rc = cmd.wait(timeout)
        cmd.kill()
        sitl.stop()  # writes truth.json before the proxies go
    return load_result(
        base, sc, rc=rc, lines=list(cmd.lines) if cmd is not None else [],
        sim_stats=sitl.exit_stats, proxy_stats=[p.stats for p in proxies],
    )  # fmt: skip


def load_result(base: Path, scenario, **kw) -> FlightResult:
    """A flight's files (``base``/commander, ``base``/truth) read back as a FlightResult."""
    from flightvf.scenario import builtin

    sc = builtin(scenario) if isinstance(scenario, str) else scenario
    base = Path(base)
    log_dir, truth_dir = base / "commander", base / "truth"
    truth, cols = read_truth(truth_dir) if (truth_dir / "truth.json").exists() else ({}, {})
    summary = {}
    if (log_dir / "summary.json").exists():
        summary = json.loads((log_dir / "summary.json").read_text())
    ticks: list[dict] = []
    if (log_dir / "ticks.csv").exists():
        with open(log_dir / "ticks.csv", newline="") as f:
            ticks = list(csv.DictReader(f))
    kw.setdefault("rc", summary.get("exit_code"))
    kw.setdefault("lines", [])
    kw.setdefault("sim_stats", None)
    return FlightResult(
        log_dir=log_dir,
        truth_dir=truth_dir,
        summary=summary,
        ticks=ticks,
        truth=truth,
        truth_cols=cols,
        scenario=sc,
        **kw,
    )


# ---------------------------------------------------------------------------
# The figures of one flight (docs/results/flight.md)
# ---------------------------------------------------------------------------

SETTLE = 5.0  # s of following before the path error counts
FREE_FOR = 2.5  # s with Θ = 1 before the path error counts (a swerve takes ~2 s back)


def free_mask(res: FlightResult, t: np.ndarray, hold: float = FREE_FOR) -> np.ndarray:
    """Truth rows at times when the obstacle field has been off (Θ = 1) for ``hold`` s."""
    rows = res.follow_rows()
    tt = np.array([float(r["t"]) for r in rows])
    on = np.array([float(r["Theta"]) < 0.999 for r in rows])
    last_on = np.full(len(t), -np.inf)
    k = np.searchsorted(tt, t, side="right") - 1
    on_times = np.where(on, tt, -np.inf)
    running = np.maximum.accumulate(on_times) if len(on_times) else on_times
    ok = k >= 0
    last_on[ok] = running[k[ok]]
    return ok & (t - last_on >= hold) & (t <= tt[-1] if len(tt) else False)


def flight_figures(res: FlightResult, settle: float = SETTLE, free_for: float = FREE_FOR) -> dict:
    """Ground-truth figures of one flight (what the table in flight.md reports)."""
    t0, t1 = res.follow_window()
    t, err = res.path_error()
    settled = res.in_window(t0 + settle, t1)
    free = settled & free_mask(res, t, free_for)
    tail = res.in_window(t1 - 10.0, t1)
    rows = res.follow_rows()
    F = np.array([[float(r[k]) for k in ("Fx", "Fy", "Fz")] for r in rows])
    # Ticks are 1/rate apart in vehicle time (the logged t is an extrapolated clock).
    dFdt = np.linalg.norm(np.diff(F, axis=0), axis=1) * float(res.summary["rate_hz"])
    safety = res.follow_safety()
    return {
        "collisions": safety["collisions"],
        "landing_collisions": safety["landing_collisions"],
        "min_center": safety["min_center"],
        "min_body": safety["min_body"],
        "radius": float(res.truth["vehicle_radius"]),
        "path_last10s": float(np.mean(err[tail])),
        "path_free_max": float(np.max(err[free])) if free.any() else float("nan"),
        "path_free_n": int(free.sum()),
        "max_dFdt": float(np.max(dFdt)),
        "rate_hz": res.summary.get("achieved_rate_hz"),
        "follow_s": t1 - t0,
    }
