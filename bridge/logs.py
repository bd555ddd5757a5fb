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
from pathlib import Path
from typing import Any

import numpy as np

TICK_COLUMNS = (
    "t",
    "wall",
    "vehicle",
    "px",
    "py",
    "pz",
    "vx",
    "vy",
    "vz",
    "Fx",
    "Fy",
    "Fz",
    "cmd_vx",
    "cmd_vy",
    "cmd_vz",
    "Theta",
    "B",
    "D_h",
    "curve_distance",
    "s_star",
    "laps",
    "n_obstacles",
    "obstacle_age",
    "state_age",
    "compute_ms",
    "latency_ms",
    "mode",
    "reason",
)


def _num(x: Any) -> Any:
    if x is None:
        return ""
    try:
        f = float(x)
    except (TypeError, ValueError):
        return x
    if math.isnan(f):
        return "nan"
    if math.isinf(f):
        return "inf" if f > 0 else "-inf"
    return f"{f:.6g}"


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

    def tick(self, row: dict[str, Any]) -> None:
        if self._writer is None:
            return
        self._writer.writerow([_num(row.get(c)) for c in TICK_COLUMNS])
        self._rows += 1
        now = time.monotonic()
        if now - self._last_flush > 0.5:
            self._csv.flush()
            self._last_flush = now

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

    def summary(self, data: dict[str, Any]) -> None:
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
