"""summary.json as dataclasses: what one run did, one vehicle's link and setpoints.

A field that is not here cannot be written (a TypeError where the summary is built);
:func:`build_summary` is the one place the run's parts become it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bridge.holds import HoldTracker
from bridge.mission import Mission
from bridge.phases.follow import FollowStats
from bridge.session import Options, VehicleSession


@dataclass
class VehicleSummary:
    system_id: int
    connect: str
    flavour: str | None
    setpoints_sent: int
    setpoints_rejected: int
    link_messages: int
    link_bad: int
    signing: dict | None  # the signature verifier's verdict counts (signed links)
    statustext: list[str]
    clock_restarts: int
    position_jumps: int
    # The clock stepped back to a vehicle clock that stood still (a lockstep simulator
    # waiting while we paused): how often, and the largest step [vehicle s].
    clock_overshoots: int = 0
    clock_overshoot_max_s: float = 0.0


@dataclass
class SaturationSummary:
    """Ticks on which the field asked for more than max_speed (every one was clamped)."""

    ticks: int
    first_t: float | None
    last_t: float | None
    max_asked: float


@dataclass
class RunSummary:
    mission: str
    mission_file: str
    method: str
    outcome: str
    exit_code: int
    rate_hz: float
    ticks: int
    missed_ticks: int  # ticks the vehicle's time passed without a setpoint
    follow_vehicle_s: float
    follow_wall_s: float
    real_time_factor: float | None
    # CPU seconds of this process per wall second while following: near 1 means
    # the commander itself is the bottleneck, far below 1 that it was not scheduled.
    follow_cpu_share: float | None
    achieved_rate_hz: float | None  # ticks of the mission itself (``ticks`` adds the landing's)
    laps: float
    holds: int
    hold_s: float
    holds_by_kind: dict[str, int]
    field_errors: int
    min_B: float
    min_smooth_distance: float | None
    path_error_last10s_mean: float | None
    compute_ms_median: float
    compute_ms_p99: float
    saturated: SaturationSummary
    obstacles: dict
    landing: dict
    vehicles: list[VehicleSummary] = field(default_factory=list)
    wall_s: float = 0.0
    # the vehicle envelope said before flying: inside, reasons, warnings (bridge.envelope)
    envelope: dict = field(default_factory=dict)
    # Ticks sent after bridge.runtime.STILL_RESEND_S of wall time with the vehicle clock
    # standing still (a lost setpoint, stopped telemetry): none in a healthy lockstep.
    still_ticks: int = 0
    # Ticks the commander's extrapolated clock ran past while the vehicle's clock stood
    # still (a lockstep world waiting for the setpoint): not missed, the world waited.
    clock_ahead_ticks: int = 0
    # flightvf.busy_poll: the mode, whether it spun, its spins, hits, back-offs
    busy_poll: dict = field(default_factory=dict)


def _absolute(path: str) -> str:
    """An absolute path for the summary, so that ``plot`` finds the mission from anywhere."""
    p = Path(path)
    return str(p.resolve()) if p.exists() else path


def vehicle_summary(s: VehicleSession) -> VehicleSummary:
    v = s.link.verifier
    return VehicleSummary(
        system_id=s.spec.system_id,
        connect=s.link.connect,
        flavour=s.ident.flavour if s.ident else None,
        setpoints_sent=s.offboard.sent if s.offboard else 0,
        setpoints_rejected=s.offboard.rejected if s.offboard else 0,
        link_messages=s.link.received,
        link_bad=s.link.bad,
        signing=dict(v.counts) if v is not None else None,
        statustext=[t for _, t in s.tel.statustext] if s.tel else [],
        clock_restarts=s.tel.clock.restarts if s.tel else 0,
        position_jumps=s.tel.position_jumps if s.tel else 0,
        clock_overshoots=s.tel.clock.overshoots if s.tel else 0,
        clock_overshoot_max_s=round(s.tel.clock.overshoot_max, 4) if s.tel else 0.0,
    )


def build_summary(
    mission: Mission,
    opts: Options,
    *,
    outcome: str,
    code: int,
    wall_s: float,
    stats: FollowStats,
    holds: HoldTracker,
    obstacles: dict,
    landing: dict,
    sessions: list[VehicleSession],
    envelope: dict | None = None,
    still_ticks: int = 0,
    busy_poll: dict | None = None,
) -> RunSummary:
    st = stats
    c = np.array(st.compute_ms) if st.compute_ms else np.zeros(1)
    follow_s = st.follow_s
    follow_wall = (st.wall1 or 0.0) - (st.wall0 or 0.0)
    tail = [e for t, e in st.path_errors if st.t1 and t >= st.t1 - 10.0]
    ticks = st.follow_ticks if st.follow_ticks is not None else st.ticks
    sat = st.saturation
    h = holds.summary()
    return RunSummary(
        mission=mission.name,
        mission_file=_absolute(mission.file),
        method=mission.method,
        outcome=outcome,
        exit_code=code,
        rate_hz=opts.rate,
        ticks=st.ticks,
        missed_ticks=st.missed,
        follow_vehicle_s=follow_s,
        follow_wall_s=follow_wall,
        real_time_factor=follow_s / follow_wall if follow_wall > 0 else None,
        follow_cpu_share=(
            (st.cpu1 - st.cpu0) / follow_wall
            if follow_wall > 0 and st.cpu1 is not None and st.cpu0 is not None
            else None
        ),
        achieved_rate_hz=ticks / follow_s if follow_s > 0 else None,
        laps=st.laps,
        holds=h["holds"],
        hold_s=h["hold_s"],
        holds_by_kind=h["holds_by_kind"],
        field_errors=st.field_errors,
        min_B=st.min_B,
        min_smooth_distance=math.sqrt(2 * st.min_Dh) if math.isfinite(st.min_Dh) else None,
        path_error_last10s_mean=float(np.mean(tail)) if tail else None,
        compute_ms_median=float(np.median(c)),
        compute_ms_p99=float(np.percentile(c, 99)),
        saturated=SaturationSummary(sat.count, sat.first_t, sat.last_t, sat.max_asked),
        obstacles=obstacles,
        landing=landing,
        vehicles=[vehicle_summary(s) for s in sessions],
        wall_s=wall_s,
        envelope=envelope or {},
        still_ticks=still_ticks,
        clock_ahead_ticks=st.ahead,
        busy_poll=busy_poll or {},
    )
