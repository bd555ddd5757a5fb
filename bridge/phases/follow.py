"""Follow: the control loop on the vehicle clock, one tick per period, holds when blind.

Each tick: every vehicle's state, the obstacle estimate at t, the outer loop
(:class:`bridge.controller.FieldController` or the joint field of several vehicles),
one setpoint per vehicle and one :class:`bridge.logs.TickRow` per vehicle. It holds
(zero velocity, :class:`bridge.holds.HoldTracker`) instead of flying when it cannot
trust its inputs, in this order:

- ``clock``: a vehicle clock jumped back (> 1 s, a reboot) and has not re-synced yet;
- ``position``: a position jump the vehicle cannot have flown in the time elapsed;
- ``state``: a vehicle state older than ``link.state_timeout``;
- ``obstacles``: obstacle data older than ``obstacles.hold_after``;
- ``field``: the field raised or gave a non-finite value (its inputs are saved).

The outer loop never sends more than ``max_speed``; when the field asks for more
(near the centre of a moving curve Φ_T grows without bound, issue 14) the tick is
counted in :class:`Saturation` and said once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bridge.connection import LinkError
from bridge.controller import FieldController, JointFieldController
from bridge.logs import TickRow, command_fields, loop_fields, state_fields
from bridge.offboard import Setpoint
from bridge.runtime import Runtime
from bridge.session import ObstacleSource, VehicleSession
from flightvf.outer_loop import LoopOutput

PROGRESS_EVERY = 10.0  # vehicle s between progress lines
# A late tick missed ticks of the vehicle only if the vehicle's own time moved on by more
# than this many periods since our last tick (a lockstep world moves one tick, n physics
# steps of about a period, per setpoint; a free-running one two or more past a late tick).
MOVED_ON_PERIODS = 1.5


@dataclass
class Saturation:
    """Ticks on which the field asked for more than ``max_speed`` (the setpoint was clamped)."""

    count: int = 0
    first_t: float | None = None
    last_t: float | None = None
    max_asked: float = 0.0  # m/s, the largest ‖F‖ asked for

    def add(self, t: float, asked: float) -> bool:
        """Count one clamped tick; True on the first."""
        self.count += 1
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        self.max_asked = max(self.max_asked, asked)
        return self.count == 1


@dataclass
class FollowStats:
    """What the follow loop measured (the run summary reads it)."""

    ticks: int = 0
    missed: int = 0  # ticks the vehicle's time passed without our setpoint
    # Ticks our extrapolated clock ran past while the vehicle's stood still (a lockstep
    # world waiting for the setpoint): late in our clock, missed by no vehicle.
    ahead: int = 0
    follow_ticks: int | None = None  # ticks of the mission itself (``ticks`` adds the landing's)
    compute_ms: list[float] = field(default_factory=list)
    field_errors: int = 0
    min_B: float = math.inf
    min_Dh: float = math.inf
    path_errors: list[tuple[float, float]] = field(default_factory=list)
    laps: float = 0.0
    t0: float | None = None
    t1: float | None = None
    wall0: float | None = None
    wall1: float | None = None
    cpu0: float | None = None
    cpu1: float | None = None
    elapsed: float = 0.0  # vehicle s since the start, summed over clock restarts
    follow_s: float = 0.0  # ``elapsed`` when the mission itself ended
    saturation: Saturation = field(default_factory=Saturation)
    # the same counter for ticks with an obstacle the vehicle cannot be made safe from
    outside: Saturation = field(default_factory=Saturation)


class Follow:
    """The mission's control loop; :meth:`run` until duration/laps, a signal, or loss of control."""

    def __init__(
        self,
        rt: Runtime,
        obstacles: ObstacleSource,
        controllers: list[FieldController],
        joint: JointFieldController | None,
    ) -> None:
        self.rt = rt
        self.obstacles = obstacles
        self.controllers = controllers
        self.joint = joint
        self.stats = FollowStats()
        self.coasting = False
        self.outcome = "not started"
        self._last_now: float | None = None
        self._restarts = 0
        self._overshoots = 0
        self._points_seen = 0  # obstacle points decoded by the last tick (timelines)

    def advance(self) -> float:
        """Vehicle time now, after adding what passed since the last call to ``elapsed``.

        A restart of the vehicle clock (it jumps back, :class:`bridge.clock.VehicleClock`)
        adds nothing: the mission's time goes on where it was.
        """
        clock = self.rt.clock
        now = clock.now()
        if self._last_now is not None and clock.restarts == self._restarts:
            step = now - self._last_now
            if step < 0.0 and clock.overshoots != self._overshoots:
                # The clock stepped back to a vehicle that stood still while we paused
                # (bridge.clock.OVERSHOOT_RESET_S): what we counted since never passed.
                self.stats.elapsed = max(self.stats.elapsed + step, 0.0)
            else:
                self.stats.elapsed += max(step, 0.0)
        self._last_now, self._restarts = now, clock.restarts
        self._overshoots = clock.overshoots
        return now

    # ---- the loop ---------------------------------------------------------------------
    def start(self) -> None:
        st = self.stats
        st.t0 = self.advance()
        st.wall0 = time.monotonic()
        st.cpu0 = time.process_time()

    def run(self, regain: Callable[[VehicleSession], tuple[bool, str]]) -> None:
        """Tick until the mission ends; ``regain(session) -> (ok, outcome)`` after a mode loss.

        Raises LinkError when a vehicle is lost (nothing heard for ``link.lost_after``).
        """
        rt, m, st = self.rt, self.rt.m, self.stats
        clock = rt.clock
        period = rt.period
        self.start()
        for s in rt.sessions:
            s.streaming = False  # the loop sends the setpoints now
        rt.say(
            f"following the field ({m.method}, {m.dimension}-D, "
            f"{rt.o.rate:g} Hz on the vehicle clock"
            + (f", {m.duration:g} s" if m.duration else "")
            + (f", {m.laps:g} laps" if m.laps else "")
            + ")"
        )
        next_t = clock.now()
        restarts = clock.restarts
        last_tick_wall = time.monotonic()
        next_report = st.elapsed + PROGRESS_EVERY
        while True:
            now_t = self.advance()
            if clock.restarts != restarts:
                restarts, next_t = clock.restarts, now_t  # pace on the new clock
            if rt.stop_reason is not None:
                self.outcome = f"interrupted ({rt.stop_reason})"
                break
            if m.duration is not None and st.elapsed >= m.duration:
                # An extrapolation over our own stall (SIGSTOP, a descheduled process)
                # reads the duration as passed while a lockstep vehicle's clock stood
                # still; what the vehicle sent since steps the clock back (an overshoot,
                # bridge.clock), so read it before deciding. Seen: 30 s ended at 6-7 s.
                rt.spin(0.0)
                now_t = self.advance()
            if m.duration is not None and st.elapsed >= m.duration:
                self.outcome = "completed (duration)"
                break
            if m.laps is not None and st.laps >= m.laps:
                self.outcome = "completed (laps)"
                break
            left = rt.left_control()
            if left is not None:
                ok, outcome = regain(left)
                if ok:
                    next_t = clock.now()
                    continue
                self.outcome = outcome
                break
            lost = rt.lost_link()
            if lost is not None:
                self.outcome = f"link lost ({lost.name})"
                rt.say(f"{lost.name}: nothing heard for {m.lost_after:g} s: link lost")
                raise LinkError(self.outcome)
            rt.pace(next_t, last_tick_wall)
            self.tick()
            last_tick_wall = time.monotonic()
            if st.elapsed >= next_report:
                self._progress()
                next_report += PROGRESS_EVERY
            next_t += period
            if next_t - clock.now() > 2.0 * period:
                # The clock stepped back to a vehicle that stood still while we paused
                # (bridge.clock.OVERSHOOT_RESET_S): pace on the vehicle's time again.
                next_t = clock.now()
            behind = clock.now() - next_t
            if behind > period:
                # Late: send the next one now, and count the ticks that never went out,
                # if the vehicle's own time says they passed. A lockstep world waits for
                # each setpoint (its time moves one tick per setpoint): only our
                # extrapolated clock ran ahead of it.
                if rt.tick_moved > MOVED_ON_PERIODS * period:
                    st.missed += int(behind / period)
                else:
                    st.ahead += int(behind / period)
                next_t = clock.now()
        self.finish()

    def finish(self) -> None:
        rt, st = self.rt, self.stats
        st.t1 = self.advance()
        st.follow_s = st.elapsed
        st.follow_ticks = st.ticks
        st.wall1 = time.monotonic()
        st.cpu1 = time.process_time()
        if st.missed > 0.05 * max(st.ticks, 1):
            rt.say(
                f"WARNING: {st.missed} ticks missed against {st.ticks} sent: the commander "
                f"could not keep {rt.o.rate:g} Hz at {rt.clock.rate:.1f} x real time; lower "
                "--rate or the simulator's speed (late setpoints cost safety margin)"
            )
        sat = st.saturation
        if sat.count:
            rt.say(
                f"the field asked for more than max_speed {rt.m.max_speed:g} m/s on "
                f"{sat.count} ticks (t {sat.first_t:.2f} .. {sat.last_t:.2f} s, up to "
                f"{sat.max_asked:.3g} m/s): every setpoint was clamped to max_speed"
            )
        out_env = st.outside
        if out_env.count:
            rt.say(
                f"outside the vehicle envelope on {out_env.count} ticks (t "
                f"{out_env.first_t:.2f} .. {out_env.last_t:.2f} s, obstacles up to "
                f"{out_env.max_asked:.3g} m/s)"
            )
        if rt.holds.current is not None:
            rt.holds.end(rt.now())

    def _progress(self) -> None:
        st = self.stats
        c = st.compute_ms[-500:]
        self.rt.say(
            f"progress: {st.elapsed:.0f} s, {st.laps:.2f} laps, {st.ticks} ticks "
            f"({st.missed} missed), min B {st.min_B:.4g}, holds {self.rt.holds.count}, "
            f"tick {np.median(c):.2f} ms"
        )

    # ---- one tick ---------------------------------------------------------------------
    def _hold_reason(self, ages: list[float], obs_age: float) -> tuple[str | None, str | None]:
        """(kind, reason) of a hold the inputs call for, or (None, None)."""
        m, sessions = self.rt.m, self.rt.sessions
        for s in sessions:
            if s.tel.resyncing():
                return "clock", (f"{s.name} clock jumped back {s.tel.clock_jump:.2f} s (reboot?): "
                                 "commanding zero velocity until it is re-synced")  # fmt: skip
        for s in sessions:
            if s.tel.implausible is not None:
                return "position", f"{s.name} {s.tel.implausible}: commanding zero velocity"
        worst = max(range(len(ages)), key=ages.__getitem__)  # np.argmax's first, no array
        if ages[worst] > m.state_timeout:
            return "state", (f"{sessions[worst].name} state is {ages[worst]:.2f} s old "
                             f"(> {m.state_timeout:g} s): commanding zero velocity")  # fmt: skip
        if self.obstacles.expected and obs_age > m.hold_after:
            return "obstacles", (
                "no obstacle data yet" if math.isinf(obs_age)
                else f"obstacle data is {obs_age:.2f} s old (> {m.hold_after:g} s): "
                "not flying blind"
            )  # fmt: skip
        return None, None

    def _coast(self, obs_age: float) -> None:
        if not (self.obstacles.expected and math.isfinite(obs_age)):
            return
        coasting = obs_age > self.rt.m.coast_after
        if coasting and not self.coasting:
            self.rt.say(f"obstacle data {obs_age:.2f} s old: tracks coasting (predicted)")
        elif not coasting and self.coasting:
            self.rt.say("obstacle data fresh again")
        self.coasting = coasting

    def _field(self, t_field: float, pts: np.ndarray, vel: np.ndarray) -> list[LoopOutput]:
        st = self.stats
        if self.joint is not None:
            sessions = self.rt.sessions
            positions = np.array([s.tel.state.pos for s in sessions])
            vels = np.array([s.tel.state.vel for s in sessions])
            age = max(s.tel.state_age() for s in sessions)
            outs = self.joint.compute(
                t_field, positions, pts, vel, vels, age, self.obstacles.position_cov
            )
            st.laps = self.joint.laps.count
        else:
            s0 = self.rt.sessions[0]
            outs = [
                self.controllers[0].compute(
                    t_field,
                    s0.tel.state.pos,
                    pts,
                    vel,
                    s0.tel.state.vel,
                    s0.tel.state_age(),
                    self.obstacles.position_cov,
                )  # fmt: skip
            ]
            st.laps = self.controllers[0].laps.count
        return outs

    def tick(self) -> None:
        """One control tick for every vehicle."""
        rt, m, st = self.rt, self.rt.m, self.stats
        wall0 = time.perf_counter()
        if rt.timeline is not None:
            # Points decoded while pacing, handed to the tracker in this tick: a scan.
            seen = getattr(self.obstacles, "point_messages", 0)
            if seen != self._points_seen:
                self._points_seen = seen
                rt.timeline.mark("scan")
        t_now = self.advance()
        t_field = t_now if m.time_origin == "vehicle" else st.elapsed
        ages = [s.tel.state_age() for s in rt.sessions]
        pts, vel, obs_age = self.obstacles.estimate(t_now)
        if not m.obstacle_feedforward:  # the ablation: the field is told nothing moves
            vel = np.zeros_like(vel)
        kind, reason = self._hold_reason(ages, obs_age)
        self._coast(obs_age)
        outs: list = [None] * len(rt.sessions)
        if reason is None:
            outs = self._field(t_field, pts, vel)
            err = next((o.error for o in outs if o.error), None)
            if err is not None:
                st.field_errors += 1
                positions = np.array([s.tel.state.pos for s in rt.sessions])
                name = rt.log.field_error(positions, t_field, pts, vel, err)
                kind = "field"
                reason = f"field error {err} (inputs saved to {name}): commanding zero velocity"
        if reason is not None:
            rt.holds.start(kind, reason, t_now)
        elif rt.holds.current is not None:
            rt.holds.end(t_now)
        compute = (time.perf_counter() - wall0) * 1e3
        st.compute_ms.append(compute)
        st.ticks += 1
        for i, s in enumerate(rt.sessions):
            out = outs[i]
            flying = reason is None and out is not None and out.velocity is not None
            sent = self._send(s, out if flying else None)
            if rt.timeline is not None:
                rt.timeline.mark("sp_sent", s.link.tx_ns)
            values = dict(
                t=t_now, wall=time.time(), vehicle=s.spec.system_id, obstacle_age=obs_age,
                n_obstacles=len(pts), state_age=ages[i], compute_ms=compute,
                latency_ms=ages[i] * 1e3 + compute, mode="follow" if flying else "hold",
                reason=kind or "", laps=st.laps, **command_fields(sent.velocity),
            )  # fmt: skip
            if s.tel.state is not None:
                values.update(state_fields(s.tel.state.pos, s.tel.state.vel))
            if out is not None and out.terms is not None:
                values.update(loop_fields(out))
                self._measure(t_now, out)
            # One row built once: two dataclasses.replace() of a 35-field row cost more
            # than the rest of the row's logging.
            rt.log.tick(TickRow(**values))
        if rt.timeline is not None:
            rt.timeline.mark("tick_done")

    def _send(self, s: VehicleSession, out: LoopOutput | None) -> Setpoint:
        # Every vehicle's setpoint names the state the tick was paced on (one world's
        # time): a lockstep world steps once per state (sim.sitl.offboard).
        stamp = self.rt.tick_seen or 0.0
        if out is None:
            return s.offboard.hold(stamp, s.yaw)
        v = out.velocity
        if self.rt.m.yaw == "velocity" and float(np.hypot(v[0], v[1])) > 0.2:
            s.yaw = math.atan2(v[1], v[0])
        return s.offboard.send(Setpoint(v, s.yaw, out.accel), stamp)

    def _measure(self, t_now: float, out: LoopOutput) -> None:
        st, ft = self.stats, out.terms
        B = float(np.asarray(ft.B))
        if math.isfinite(B):
            st.min_B = min(st.min_B, B)
            st.min_Dh = min(st.min_Dh, float(np.asarray(ft.D_h)))
        st.path_errors.append((t_now, float(np.asarray(ft.curve_distance))))
        if out.outside_envelope and st.outside.add(t_now, out.obstacle_speed):
            self.rt.say(
                f"WARNING: an obstacle moves at {out.obstacle_speed:.3g} m/s, not slower than "
                "min(v_r, the vehicle's speed): outside the vehicle envelope, the margin "
                "cannot promise lam (counted in the summary)"
            )
        if out.saturated and out.F is not None:
            asked = float(np.linalg.norm(out.F))
            if st.saturation.add(t_now, asked):
                self.rt.say(
                    f"the field asks for {asked:.3g} m/s, more than max_speed "
                    f"{self.rt.m.max_speed:g} m/s: clamped (counted in the summary)"
                )
