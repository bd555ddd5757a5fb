"""What every phase of a run shares: the vehicles, the log, the holds, signals, the wait.

:meth:`Runtime.spin` is the one wait of the commander: it reads every link, keeps
our heartbeat and the zero-velocity hold streams going, and turns a signal into
:class:`~bridge.session.Interrupted` where a step may be interrupted.
:meth:`Runtime.pace` is the one pacing loop (the follow phase and the safe landing
both tick on it) and :meth:`Runtime.lost_link` the one lost-link check.
"""

from __future__ import annotations

import math
import select
import signal
import time

from bridge.clock import VehicleClock
from bridge.holds import HoldTracker
from bridge.logs import RunLog
from bridge.mission import Mission
from bridge.session import Interrupted, Options, VehicleSession
from flightvf.busy_poll import BusyPoll
from flightvf.timeline import Timeline

# Wall seconds without a move of the vehicle clock before a tick goes out anyway: longer
# than a lockstep tick on a loaded machine (the longest wait seen with a lidar on the
# shared 2 cores was 0.49 s, most are under 0.1 s), shorter than PX4's COM_OF_LOSS_T
# (1 s) at real time.
STILL_RESEND_S = 0.25
# time_boot_ms's rounding: a vehicle stamp one period on may read half a millisecond short.
STAMP_ROUNDING_S = 0.0005


class Runtime:
    """The sessions, log and holds of one run, and the loop primitives on them."""

    def __init__(self, mission: Mission, opts: Options, log: RunLog) -> None:
        self.m = mission
        self.o = opts
        self.log = log
        self.sessions: list[VehicleSession] = []
        self.stop_reason: str | None = None
        self.interruptible = False
        self.landing = False  # the safe landing is under way (a second signal hurries it)
        self.hurry = False  # a second signal: skip the safe landing
        self.holds = HoldTracker(say=self.say)
        self._next_hb = 0.0
        # The vehicle's newest stamp at the last tick: the state its setpoints answer
        # (their time_boot_ms), and how far it moved from the tick before (vehicle s; 0
        # across a restart of the vehicle clock).
        self.tick_seen: float | None = None
        self.tick_moved = 0.0
        self._tick_restarts = 0
        self.still_ticks = 0  # ticks sent after STILL_RESEND_S without a move of the vehicle
        # FLIGHTVF_TIMELINE: when each tick's state came and its setpoint went out
        self.timeline = Timeline.from_env("commander")
        # Spins on the links for up to its bound after each send of ours (a lockstep
        # simulator's answer, its state, comes within about a tick's work).
        self.busy = BusyPoll(mode=opts.busy_poll, bound=opts.busy_poll_bound)
        log.timeline = self.timeline

    @property
    def period(self) -> float:
        return 1.0 / self.o.rate

    @property
    def clock(self) -> VehicleClock:
        return self.sessions[0].tel.clock

    def now(self) -> float:
        return self.clock.now()

    def say(self, text: str) -> None:
        t = None
        if self.sessions and self.sessions[0].tel is not None and self.sessions[0].tel.clock.valid:
            t = self.sessions[0].tel.clock.now()
        self.log.say(text, t)

    # ---- signals ----------------------------------------------------------------------
    def on_signal(self, signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if self.stop_reason is None:
            self.stop_reason = name
            self.log.say(f"{name}: ending the mission, landing")
        elif self.landing and not self.hurry:
            self.hurry = True
            self.log.say(f"{name} again: landing at once, where the vehicle is")
        else:
            self.log.say(f"{name} again: landing is already under way")

    def check_stop(self) -> None:
        if self.stop_reason is not None:
            raise Interrupted(self.stop_reason)

    # ---- the wait ---------------------------------------------------------------------
    def spin(self, dt: float) -> None:
        """Wait up to ``dt`` wall seconds: read every link, keep heartbeats and setpoint streams."""
        fds = [s.link.conn.fd for s in self.sessions if s.link.conn.fd is not None]
        if dt > 0 and fds and self.busy.enabled:
            for fd in fds:
                self.busy.register(fd)
            sent = max(s.link.tx_ns for s in self.sessions) * 1e-9
            if self.busy.wait(min(sent + self.busy.bound, time.perf_counter() + dt)):
                dt = 0.0
        if dt > 0 and fds:
            try:
                select.select(fds, [], [], dt)
            except (OSError, ValueError):
                time.sleep(dt)
        elif dt > 0:
            time.sleep(dt)
        for s in self.sessions:
            s.link.pump()
        now = time.monotonic()
        if now >= self._next_hb:
            for s in self.sessions:
                s.link.send_heartbeat()
            self._next_hb = now + 1.0
        period = self.period
        for s in self.sessions:
            if not s.streaming or s.offboard is None:
                continue
            # At the rate on the vehicle clock, and never slower than that in wall time:
            # a lockstep simulator advances only when setpoints arrive, so waiting for its
            # clock to move would stop both. Or once the vehicle's own stamps moved a
            # period, as pace ticks: our clock, held ahead of a lockstep world at a rate
            # estimate it dragged down, left only the wall bound (the world at ~1x).
            valid = s.tel is not None and s.tel.clock.valid
            t = s.tel.clock.now() if valid else 0.0
            stamp = s.tel.clock.t_last if valid else -math.inf
            if (
                (valid and t - s.last_stream_t >= period)
                or self._moved_a_period(stamp, s.last_stream_seen)
                or now - s.last_stream_wall >= period
            ):
                # Stamped with the state it answers: a lockstep world steps once per
                # state, so the hold sent again at the wall bound does not step it twice.
                s.offboard.hold(stamp if valid else 0.0, s.yaw)
                s.last_stream_t = t
                s.last_stream_seen = stamp
                s.last_stream_wall = now
        if self.interruptible and self.stop_reason is not None:
            raise Interrupted(self.stop_reason)

    def pace(self, next_t: float, last_wall: float) -> None:
        """Spin until vehicle time ``next_t`` has come on a vehicle clock that moved since
        the last tick; after ``STILL_RESEND_S`` of wall time without a move, tick anyway.

        A lockstep simulator moves its clock only when our setpoint arrives, and then by
        one tick. Ticking on the extrapolated clock alone, or at one period of wall time,
        sent a second setpoint while the world was still computing the first (a slow
        tick: a lidar scan's thousands of returns), and the world took both in one wait:
        47 ticks per vehicle second against 25 asked, one setpoint in three never flown.
        So a tick waits for the vehicle's newest timestamp to pass the one it was computed
        on. The wall bound stays as a resend for a setpoint lost on the way (a lockstep
        world would wait for it) and for a vehicle whose telemetry stopped; it is longer
        than a loaded lockstep tick, and well inside PX4's offboard-loss time. A resend
        answers the same state as the setpoint before it (:attr:`tick_seen`, its stamp):
        a world that was only slow had stepped on that one, and does not step again.
        """
        clock = self.clock
        seen, restarts = self.tick_seen, self._tick_restarts
        timeline = self.timeline
        if timeline is not None:
            timeline.mark("idle")
        # The vehicle's own stamps moved a period on since the last tick: its tick has
        # come whatever our extrapolation says (a lockstep world moves one tick per
        # setpoint; a rate estimate it dragged down made pace wait for the wall bound).
        while True:
            same = seen is not None and clock.restarts == restarts
            moved = not same or (clock.t_last or 0.0) > seen
            if moved and (
                (same and self._moved_a_period(clock.t_last or 0.0, seen)) or clock.now() >= next_t
            ):
                break
            if time.monotonic() - last_wall >= max(self.period, STILL_RESEND_S):
                self.still_ticks += 1
                if timeline is not None:
                    timeline.mark("still")
                break
            # Waiting for the vehicle to move, sleep in select until its state arrives;
            # else until our time comes. Never spin on a zero timeout: a spinning
            # commander takes the CPU a lockstep simulator on the same (shared, 2-core)
            # machine needs to send that state.
            remaining = clock.wall_for(next_t - clock.now()) if moved else 0.002
            self.spin(min(max(remaining, 0.0001), 0.002))
        self.spin(0.0)
        for s in self.sessions:
            s.link.flush_points()  # everything read so far is this tick's to see
        if timeline is not None and clock.restarts != restarts:
            timeline.mark("clock_restart")
        stamp = clock.t_last
        same = seen is not None and stamp is not None and clock.restarts == restarts
        self.tick_moved = stamp - seen if same else 0.0
        self.tick_seen, self._tick_restarts = stamp, clock.restarts
        if timeline is not None:
            timeline.mark("state_rx", self.sessions[0].tel.clock_rx_ns)
            timeline.mark("paced")

    def _moved_a_period(self, stamp: float, seen: float) -> bool:
        """The vehicle's newest stamp is a period (of its own time) past ``seen``."""
        return stamp - seen >= self.period - STAMP_ROUNDING_S

    def lost_link(self) -> VehicleSession | None:
        """The first vehicle not heard for ``link.lost_after`` wall seconds, if any."""
        return next((s for s in self.sessions if self.silent(s)), None)

    def silent(self, s: VehicleSession) -> bool:
        """No heartbeat from this vehicle for ``link.lost_after`` wall seconds."""
        if s.tel is None or s.tel.last_heartbeat_wall is None:
            return False
        return time.monotonic() - s.tel.last_heartbeat_wall > self.m.lost_after

    def left_control(self) -> VehicleSession | None:
        """The first vehicle out of our control mode (OFFBOARD / GUIDED), if any."""
        return next((s for s in self.sessions if not s.tel.in_control_mode()), None)
