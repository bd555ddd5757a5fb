"""Run directory: .tlog per vehicle, per-tick CSV, events, field errors with inputs, JSON summary.

Layout of ``--log-dir``::

    vehicle<id>.tlog     MAVLink both ways (pymavlink's tools, ground stations read it)
    ticks.csv            one row per vehicle per control tick (columns: TICK_COLUMNS)
    events.log           every message the commander printed, with wall and vehicle time
    field_error_<k>.npz  the inputs (p, t, points, velocities) of a field evaluation that failed
    summary.json         what happened: outcome, exit code, ticks, holds, rates, margins
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightvf.outer_loop import LoopOutput


@dataclass
class TickRow:
    """One row of ticks.csv: one vehicle, one control tick. The columns are the fields.

    A misspelt column is a TypeError where the row is built, not an empty column.
    ``None`` is written as an empty cell (e.g. F before the first field evaluation).
    New columns from the outer loop's :class:`~flightvf.outer_loop.LoopOutput` go into
    :func:`loop_fields` (the one place a LoopOutput becomes row fields) and here.
    """

    t: float
    wall: float
    vehicle: int
    px: float | None = None
    py: float | None = None
    pz: float | None = None
    vx: float | None = None
    vy: float | None = None
    vz: float | None = None
    Fx: float | None = None
    Fy: float | None = None
    Fz: float | None = None
    cmd_vx: float | None = None
    cmd_vy: float | None = None
    cmd_vz: float | None = None
    Theta: float | None = None
    B: float | None = None
    D_h: float | None = None
    curve_distance: float | None = None
    s_star: float | None = None
    laps: float | None = None
    n_obstacles: int | None = None
    obstacle_age: float | None = None
    state_age: float | None = None
    compute_ms: float | None = None
    latency_ms: float | None = None
    mode: str = ""
    reason: str = ""
    saturated: int | None = None  # 1: the field asked for more than max_speed (clamped)
    margin: float | None = None  # δ (m): the clearance flown is λ + δ (flightvf.vehicle_model)
    approach_speed: float | None = None  # w (m/s) the margin was sized for
    obstacle_speed: float | None = None  # m/s, the fastest obstacle point this tick
    outside_envelope: int | None = None  # 1: that obstacle is one the vehicle cannot escape
    uncertainty: float | None = None  # m, the largest 3σ distance error of a tracked point

    def cells(self) -> list[str]:
        return [_num(getattr(self, c)) for c in TICK_COLUMNS]


TICK_COLUMNS = tuple(f.name for f in fields(TickRow))


def state_fields(pos: np.ndarray, vel: np.ndarray) -> dict[str, float]:
    """The vehicle state (world frame) as row fields."""
    return dict(px=pos[0], py=pos[1], pz=pos[2], vx=vel[0], vy=vel[1], vz=vel[2])


def command_fields(velocity: np.ndarray) -> dict[str, float]:
    """What went out on the wire as row fields."""
    return dict(cmd_vx=velocity[0], cmd_vy=velocity[1], cmd_vz=velocity[2])


def loop_fields(out: LoopOutput) -> dict[str, float]:
    """A LoopOutput (the field, its terms, its scalar flags and margins) as row fields.

    Every scalar field of LoopOutput (``saturated`` today) goes into the column of the
    same name, so a new one (e.g. a safety ``margin``) needs only its TickRow field;
    ``tests/test_bridge_phases.py`` fails while that column is missing.
    """
    row: dict[str, float] = {}
    for f in fields(out):
        value = getattr(out, f.name)
        if isinstance(value, bool):
            row[f.name] = int(value)
        elif isinstance(value, (int, float)):
            row[f.name] = value
    if out.F is not None:
        F = np.zeros(3)
        F[: len(out.F)] = out.F
        row.update(Fx=F[0], Fy=F[1], Fz=F[2])
    ft = out.terms
    if ft is not None:
        row.update(
            Theta=float(np.asarray(ft.Theta)),
            B=float(np.asarray(ft.B)),
            D_h=float(np.asarray(ft.D_h)),
            s_star=float(np.asarray(ft.s_star)),
            curve_distance=float(np.asarray(ft.curve_distance)),
        )
    return row


def _num(x: Any) -> Any:
    # Every column of every tick comes through here; "g" already writes nan, inf, -inf.
    if x is None:
        return ""
    try:
        return f"{float(x):.6g}"
    except (TypeError, ValueError):
        return x


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        f = float(x)
        return f if math.isfinite(f) else str(f)
    if isinstance(x, np.integer):
        return int(x)
    return x


class RunLog:
    """Writes one run directory, flushed often so that a killed run still leaves its log."""

    def __init__(self, log_dir: str | os.PathLike | None, *, echo: bool = True) -> None:
        self.dir = Path(log_dir) if log_dir is not None else None
        self.echo = echo
        self._csv = None
        self._writer = None
        self._events = None
        self._rows = 0
        self._errors = 0
        self._last_flush = time.monotonic()
        self.timeline = None  # a flightvf.timeline.Timeline: marks each periodic flush
        if self.dir is not None:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(self.dir / "ticks.csv", "w", newline="")  # noqa: SIM115
            self._writer = csv.writer(self._csv)
            self._writer.writerow(TICK_COLUMNS)
            self._events = open(self.dir / "events.log", "w")  # noqa: SIM115

    def tlog_path(self, system_id: int) -> str | None:
        return str(self.dir / f"vehicle{system_id}.tlog") if self.dir is not None else None

    def say(self, text: str, t_vehicle: float | None = None) -> None:
        """A message for the user (stdout) and for events.log."""
        stamp = (
            f"[t={t_vehicle:8.3f}] " if t_vehicle is not None and math.isfinite(t_vehicle) else ""
        )
        line = f"{stamp}{text}"
        if self.echo:
            print(line, flush=True)
        if self._events is not None:
            self._events.write(f"{time.time():.3f} {line}\n")
            self._events.flush()

    def tick(self, row: TickRow) -> None:
        if not isinstance(row, TickRow):
            raise TypeError(f"a tick row is a TickRow, not {type(row).__name__}")
        if self._writer is None:
            return
        self._writer.writerow(row.cells())
        self._rows += 1
        now = time.monotonic()
        if now - self._last_flush > 0.5:
            self._csv.flush()
            self._last_flush = now
            if self.timeline is not None:
                self.timeline.mark("log_flush")

    def field_error(
        self, p: np.ndarray, t: float, points: np.ndarray, velocities: Any, error: str
    ) -> str | None:
        """Save the inputs of a failed field evaluation; returns the file name."""
        self._errors += 1
        if self.dir is None:
            return None
        name = f"field_error_{self._errors}.npz"
        vel = np.zeros((0,)) if velocities is None else np.asarray(velocities, dtype=float)
        np.savez(
            self.dir / name,
            p=np.asarray(p, dtype=float),
            t=float(t),
            points=np.asarray(points, dtype=float),
            velocities=vel,
            error=np.array(error),
        )
        return name

    def summary(self, data: Any) -> None:
        """summary.json from a dict or a dataclass (e.g. :class:`bridge.summary.RunSummary`)."""
        if is_dataclass(data):
            data = asdict(data)
        if self.dir is None:
            return
        with open(self.dir / "summary.json", "w") as f:
            json.dump(_jsonable(data), f, indent=2, sort_keys=True)
            f.write("\n")

    def close(self) -> None:
        for f in (self._csv, self._events):
            if f is not None:
                f.close()
        self._csv = self._events = self._writer = None
