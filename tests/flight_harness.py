"""Fly a mission with the real simulator and the real commander, as two processes.

Usage::

    from tests.flight_harness import fly

    res = fly(tmp_path, "paper-2d-static", MISSION_TOML, duration=10)
    assert res.rc == 0, res.text
    assert res.truth["collisions"] == 0        # the simulator's ground truth
    err = res.path_error()                     # true distance to c(s, t) per truth row

What it does, every time the same way:

- picks free loopback ports (one per vehicle), starts ``python -m bridge.cli`` listening
  on them, then ``python -m sim.sitl.cli`` through :class:`tests.sitl_process.SitlProcess`
  with ``--truth-dir`` (sim/sitl/truth.py) sending to them. The mission text may name the ports
  as ``{port0}``, ``{port1}``, ... (multi-vehicle missions give each its connect string);
- ``lockstep=True``: the simulator advances one setpoint period per setpoint
  (reproducible, as fast as both processes go); otherwise it runs at ``speed``;
- with ``proxy=dict(loss=..., jitter=..., seed=..., transform=...)`` a
  :class:`tests.udp_proxy.UdpProxy` sits between each vehicle and the commander;
- ``during(flight)`` runs while both processes are up (inject faults there: kill the
  commander, start an outage, send as a rogue client);
- waits with timeouts and always stops both processes (commander: SIGKILL if still
  running; simulator: SIGTERM, then SIGKILL), even when an assertion fails;
- returns a :class:`FlightResult` with the commander's exit code, output, summary.json,
  ticks.csv, and the simulator's truth.json / truth.csv and EXIT counters.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import textwrap
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flightlab.demo import path_error as _path_error
from flightlab.demo import read_truth
from tests.sitl_process import ROOT, SitlProcess, free_udp_ports
from tests.udp_proxy import UdpProxy

DEFAULT_SPEED = 4.0
DEFAULT_RATE = 25.0  # setpoints per vehicle second


class CommanderProcess:
    """``python -m bridge.cli`` as a process; its output collected line by line."""

    def __init__(self, mission: Path, port: int, log_dir: Path, rate: float, *extra: str) -> None:
        cmd = [
            sys.executable, "-m", "bridge.cli", str(mission),
            "--connect", f"udpin:127.0.0.1:{port}", "--rate", f"{rate:g}",
            "--log-dir", str(log_dir), *extra,
        ]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout: float) -> bool:
        """True once a line containing ``text`` was printed (False on timeout or exit)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in ln for ln in list(self.lines)):
                return True
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        return any(text in ln for ln in list(self.lines))

    def wait(self, timeout: float) -> int | None:
        """The exit code, or None if it is still running after ``timeout`` wall seconds."""
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        self._t.join(2)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._t.join(2)

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


@dataclass
class Flight:
    """The live processes, handed to ``during``."""

    sitl: SitlProcess
    commander: CommanderProcess
    proxies: list[UdpProxy]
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
        return t, _path_error(self.scenario.curve, t, P)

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
    lockstep: bool = False,
    during=None,
    timeout: float = 90.0,
    name: str = "flight",
) -> FlightResult:
    """Fly ``mission`` (TOML text, ``{portN}`` placeholders allowed) against ``scenario``."""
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
        # Run free (at ``speed``) after 50 ms wall without a setpoint: the commander's
        # proof-of-life stream before OFFBOARD is paced on the vehicle clock, which a
        # lockstep world only moves on setpoints (a stall of > 0.5 s vehicle time makes
        # PX4 refuse OFFBOARD; see docs/results/flight.md).
        args += ["--lockstep", "--lockstep-dt", f"{1.0 / rate:g}", "--lockstep-timeout", "0.05"]
    rc = None
    cmd = None
    with ExitStack() as stack:
        proxies = []
        for sp, cp in zip(sim_ports, cmd_ports):
            if proxy is None:
                break
            proxies.append(stack.enter_context(UdpProxy(sp, cp, **proxy)))
        # The commander first: it binds its port(s) and imports while the simulator starts.
        cmd = CommanderProcess(mission_path, cmd_ports[0], log_dir, rate, *cmd_args)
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
