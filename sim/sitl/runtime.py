"""The SITL main loop: physics, links, endpoints and pacing in one thread.

Pacing (simulated time vs wall time):

- ``speed`` = N: simulated time runs N x wall time (1.0 is real time);
  ``speed=None``: as fast as the CPU allows.
- lockstep: the world advances ``lockstep_dt`` simulated seconds each time every
  vehicle that is streaming setpoints has sent a new one, then sends telemetry
  (SYSTEM_TIME, LOCAL_POSITION_NED and ATTITUDE_QUATERNION after every tick, so a
  commander that waits for fresh state never stalls). How long the world waits for a vehicle's next
  setpoint depends on what the vehicle is doing:

  - in offboard control (armed, OFFBOARD / GUIDED) it is strict: the world waits up
    to ``offboard_timeout`` wall seconds (seconds, not milliseconds), so a commander
    that pauses (GC, a loaded machine) finds the world where it left it and the
    encounter it flies does not depend on the machine's load. Each wait longer than
    ``lockstep_timeout`` is counted as a stall (:attr:`SitlRuntime.lock`);
  - otherwise (before OFFBOARD: pre-arm, take-off, PX4's proof-of-life stream, which
    the commander paces partly on a clock that moves only with its setpoints; after
    the stream stops) ``lockstep_timeout`` wall seconds, then the world runs at
    ``speed`` so takeoffs, timeouts and failsafes still happen.

  When a vehicle in offboard control sends nothing for ``offboard_timeout`` (the
  commander died or hangs), the world runs free at ``speed`` and PX4's offboard-loss
  failsafe acts as on a real vehicle (said in the log and counted as a fallback).
- free-running guard: with ``speed`` above real time and ``setpoint_rate`` given (the
  rate the commander was asked to stream at, Hz of vehicle time), an armed vehicle (its
  take-off and offboard control) whose setpoints arrive at less than ``GUARD_FRACTION``
  of that rate over the
  last ``GUARD_WINDOW_S`` of vehicle time (judged after ``GUARD_MIN_SPAN_S``), or that
  hears nothing for ``GUARD_SILENCE_S`` after a stream had begun, means the
  commander cannot follow the simulator: the world switches to (strict from arming) lockstep at
  ``1 / setpoint_rate`` per setpoint for the rest of the run, says so in the log and in
  :meth:`SitlRuntime.stats`. A simulator that runs faster than its commander silently
  degrades what the flight measures (missed ticks, held setpoints flown longer).

The loop never blocks on the network: sockets are non-blocking and select() only
waits until the next physics step is due. Heartbeats also go out once per wall second
when simulated time stands still.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import select
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.busy_poll import DEFAULT_BOUND_S, MODES, BusyPoll
from flightvf.timeline import Timeline
from sim.sitl import px4_modes as px4
from sim.sitl.link import UdpLink
from sim.sitl.obstacle_publisher import POINTS_COMPID, ObstaclePublisher
from sim.sitl.vehicle_endpoint import VehicleEndpoint

log = logging.getLogger(__name__)

COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG

MAX_STEPS_PER_ROUND = 24  # physics steps between two looks at the network
STALL_LOG_S = 0.5  # a lockstep wait this long (wall) gets its own log line
STANDSTILL_TIME_S = 0.02  # wall s between SYSTEM_TIMEs while the world waits (strict)
GUARD_WINDOW_S = 1.0  # vehicle s of setpoints the free-running guard judges the rate on
GUARD_FRACTION = 0.8  # below this share of the asked rate the commander cannot follow
GUARD_MIN_SPAN_S = 0.25  # vehicle s armed before the guard judges
# Vehicle s an armed vehicle may go without a setpoint once a stream began (6 periods at
# 25 Hz): the rate is judged on setpoints, so a silent commander must be judged apart.
GUARD_SILENCE_S = 0.25
GUARD_LOCKSTEP_TIMEOUT = 0.05  # after the guard's switch, as the flight harness runs
# Wall seconds a waiting round sleeps in select when nothing arrives (a setpoint wakes it
# at once): fine enough for the standstill SYSTEM_TIME and the lockstep timeouts.
WAIT_POLL_S = 0.005
TICK_MESSAGES = ("SYSTEM_TIME", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")  # every tick


@dataclass
class Pacing:
    speed: float | None = 1.0
    lockstep: bool = False
    lockstep_dt: float = 0.02
    lockstep_timeout: float = 1.0
    # Wall seconds a vehicle in offboard control is waited for; None: lockstep_timeout
    # (the lockstep of before, which ran free after the same short wait in any mode).
    offboard_timeout: float | None = None
    setpoint_rate: float | None = None  # Hz of vehicle time asked of the commander (guard)
    strict_from: str = "offboard"  # "offboard" | "armed": when the strict wait begins
    # After a lockstep tick, poll the sockets without blocking for up to busy_poll_bound
    # wall s before blocking (flightvf.busy_poll): "auto" | "on" | "off".
    busy_poll: str = "auto"
    busy_poll_bound: float = DEFAULT_BOUND_S

    def __post_init__(self) -> None:
        if self.speed is not None and not self.speed > 0.0:
            raise ValueError(
                f"speed must be > 0 (or None for as fast as possible), got {self.speed}"
            )
        if not self.lockstep_dt > 0.0:
            raise ValueError("lockstep_dt must be > 0")
        if self.offboard_timeout is not None and not self.offboard_timeout > 0.0:
            raise ValueError("offboard_timeout must be > 0")
        if self.setpoint_rate is not None and not self.setpoint_rate > 0.0:
            raise ValueError("setpoint_rate must be > 0")
        if self.strict_from not in ("offboard", "armed"):
            raise ValueError(f"strict_from must be 'offboard' or 'armed', got {self.strict_from!r}")
        if self.busy_poll not in MODES:
            raise ValueError(f"busy_poll must be one of {', '.join(MODES)}, got {self.busy_poll!r}")
        if not self.busy_poll_bound >= 0.0:
            raise ValueError("busy_poll_bound must be >= 0")

    @property
    def strict_timeout(self) -> float:
        """Wall seconds to wait for a vehicle in offboard control (never less than the
        short timeout: strict must not be looser than the lockstep of the other modes)."""
        if self.offboard_timeout is None:
            return self.lockstep_timeout
        return max(self.offboard_timeout, self.lockstep_timeout)

    @property
    def guarded(self) -> bool:
        """The free-running guard is on: faster than real time and a rate to hold it to."""
        fast = self.speed is None or self.speed > 1.0
        return not self.lockstep and fast and self.setpoint_rate is not None


@dataclass
class LockstepStats:
    """What the lockstep waited for: the sim's summary (EXIT line) and log report it."""

    steps: int = 0  # lockstep ticks (setpoints of every live vehicle)
    strict_steps: int = 0  # of them, with a vehicle in offboard control
    sim_s: float = 0.0  # vehicle seconds advanced by lockstep ticks
    strict_sim_s: float = 0.0  # of them, by strict ticks following a strict tick
    wall_s: float = 0.0  # wall seconds between those consecutive strict ticks, summed
    stalls: int = 0  # strict waits longer than lockstep_timeout (ran free before)
    stall_wall_s: float = 0.0  # their wall time, summed
    max_wait_s: float = 0.0  # the longest strict wait
    # Wall seconds of those strict ticks spent waiting for the setpoints (the commander's
    # turn-around and the wire): the rest of ``wall_s`` is the simulator's own work.
    wait_s: float = 0.0
    # CPU seconds of this process over those ticks: on a shared machine the wall time
    # says more about the other load than about the simulator.
    cpu_s: float = 0.0
    fallbacks: int = 0  # strict waits that reached offboard_timeout: ran free
    fallback_t: list[float] = field(default_factory=list)  # vehicle time of each

    def as_dict(self) -> dict:
        return {
            "steps": self.steps,
            "strict_steps": self.strict_steps,
            "sim_s": round(self.sim_s, 4),
            "strict_sim_s": round(self.strict_sim_s, 4),
            "strict_wall_s": round(self.wall_s, 4),
            "stalls": self.stalls,
            "stall_wall_s": round(self.stall_wall_s, 4),
            "max_wait_s": round(self.max_wait_s, 4),
            "strict_wait_s": round(self.wait_s, 4),
            "strict_cpu_s": round(self.cpu_s, 4),
            "fallbacks": self.fallbacks,
            "fallback_t": [round(t, 3) for t in self.fallback_t],
        }


class SitlRuntime:
    """Runs a World with one endpoint (and optionally one obstacle publisher) per vehicle."""

    def __init__(
        self,
        world,
        endpoints: list[VehicleEndpoint],
        publishers: list[ObstaclePublisher],
        pacing: Pacing,
    ) -> None:
        self.world = world
        self.endpoints = endpoints
        self.publishers = publishers
        self.pacing = pacing
        self._link_owner: dict[int, tuple[UdpLink, VehicleEndpoint]] = {}
        for ep in endpoints:
            for link in ep.links:
                self._link_owner[link.fileno()] = (link, ep)
        self._fds = list(self._link_owner)
        self._links = [link for link, _ep in self._link_owner.values()]
        for pub in publishers:
            if pub.link.fileno() not in self._link_owner:
                self._links.append(pub.link)
        # The obstacle systems a link carries: commands addressed to them go there.
        self._publishers_on: dict[int, list[ObstaclePublisher]] = {}
        for pub in publishers:
            self._publishers_on.setdefault(pub.link.fileno(), []).append(pub)
        self._wall0 = time.perf_counter()
        self._sim0 = world.t
        self._lock_pending: set[int] = set()
        self._lock_last: dict[int, float] = {}
        self._wait_since: float | None = None  # wall time the world began to wait (strict)
        self._standstill_sent = 0.0  # wall time of the last standstill SYSTEM_TIME
        self._last_strict_wall: float | None = None  # wall time of the last strict tick
        self._last_strict_cpu = 0.0  # process time then
        self._fallen: set[int] = set()  # vehicles whose strict wait ran out (said once)
        self.lock = LockstepStats()
        # The free-running guard: vehicle times of recent setpoints in offboard control.
        self._sp_times: dict[int, collections.deque[float]] = {}
        self._armed_since: dict[int, float] = {}
        self._sp_last: dict[int, float] = {}  # vehicle time of each one's latest setpoint
        self.guard: dict | None = None  # set when the guard switched to lockstep
        self.stopped = False
        self.rounds = 0
        self.handler_errors = 0
        self.truth = None  # a sim.sitl.truth.TruthRecorder, updated every physics step
        # FLIGHTVF_TIMELINE: when each tick's setpoint came and its telemetry went out
        self.timeline = Timeline.from_env("sim")
        self.busy = BusyPoll(self._fds, pacing.busy_poll, pacing.busy_poll_bound)
        self._spin_until = 0.0  # perf_counter s: a wait before this spins first

    # ------------------------------------------------------------ network
    def poll(self, timeout: float) -> None:
        """Wait at most ``timeout`` wall seconds for traffic, then dispatch all of it.
        Within the busy-poll's bound after a lockstep tick the wait spins first: the
        commander's setpoint is then read as it lands, not after a wake-up."""
        if timeout > 0.0 and self._spin_until > 0.0:
            if self.busy.wait(min(self._spin_until, time.perf_counter() + timeout)):
                timeout = 0.0
        if timeout > 0.0:
            try:
                select.select(self._fds, [], [], timeout)
            except InterruptedError:
                pass
        t = self.world.t
        for fd, (link, ep) in self._link_owner.items():
            pubs = self._publishers_on.get(fd)
            for rx in link.receive():
                if pubs and rx.msg.get_msgId() == COMMAND_LONG:
                    if self._to_publisher(pubs, rx, ep.sysid):
                        continue
                try:
                    tick = ep.handle(rx, t)
                    ep.flush_pending()
                except Exception:  # one bad message must never take the vehicle down
                    self.handler_errors += 1
                    log.exception("vehicle %d: error handling %s", ep.index, rx.msg.get_type())
                    continue
                if tick:
                    if self.timeline is not None:
                        self.timeline.mark("sp_rx", link.rx_ns)
                    self._lock_pending.add(ep.index)
                    self._lock_last[ep.index] = time.perf_counter()
                    self._fallen.discard(ep.index)
                    if self.pacing.guarded:
                        self._guard(ep, t)

    def _to_publisher(self, pubs: list[ObstaclePublisher], rx, sysid: int) -> bool:
        """A COMMAND_LONG for an obstacle system on this link: handled and acknowledged
        there (from the component addressed, else the points' component)."""
        msg = rx.msg
        for pub in pubs:
            # (a vehicle configured with the obstacle system's id keeps its commands)
            if msg.target_system == pub.sysid != sysid:
                try:
                    result = pub.command(msg)
                except Exception:  # a hostile command must never take the vehicle down
                    self.handler_errors += 1
                    log.exception("obstacle system %d: error handling a command", pub.sysid)
                    return True
                ack = mavlink.MAVLink_command_ack_message(msg.command, result)
                comp = msg.target_component or POINTS_COMPID
                rx.link.send(ack, pub.sysid, comp, rx.addr)
                return True
        return False

    @staticmethod
    def _in_offboard(ep: VehicleEndpoint) -> bool:
        """Armed in offboard control (PX4 OFFBOARD; ArduPilot GUIDED maps to it)."""
        return ep.armed and ep.mode == px4.OFFBOARD

    def _strict(self, ep: VehicleEndpoint) -> bool:
        """Is the world waiting strictly for this vehicle's setpoints? In offboard control
        (``strict_from = "offboard"``), or from arming to disarm (``"armed"``: the
        take-off too, which PX4 flies blind while the commander streams its hold)."""
        if self.pacing.strict_from == "armed":
            return ep.armed
        return self._in_offboard(ep)

    # ------------------------------------------------------------ the guard
    def _guard(self, ep: VehicleEndpoint, t: float) -> None:
        """One setpoint at vehicle time ``t`` while free-running faster than real time."""
        i = ep.index
        self._sp_last[i] = t
        # Judged from arming on, not from OFFBOARD only: the commander streams its hold at
        # the setpoint rate through the take-off, and at --speed max one that cannot keep
        # up lost OFFBOARD to the offboard-loss failsafe within 1.4 vehicle s of switching,
        # before a first judgement (the demo's flight then had no tick at all).
        if not ep.armed:
            self._armed_since.pop(i, None)
            self._sp_times.pop(i, None)
            return
        since = self._armed_since.setdefault(i, t)
        times = self._sp_times.setdefault(i, collections.deque())
        times.append(t)
        while times and times[0] < t - GUARD_WINDOW_S:
            times.popleft()
        span = times[-1] - times[0]
        if t - since < GUARD_MIN_SPAN_S or span <= 0.0:
            # Judge a few periods of offboard control at least (not the switch itself),
            # but not a full window only: far behind, the offboard-loss failsafe can end
            # each OFFBOARD stint before a window is full.
            return
        rate = float(self.pacing.setpoint_rate)
        achieved = (len(times) - 1) / span  # setpoint intervals per vehicle second
        if achieved < GUARD_FRACTION * rate:
            self._switch_to_lockstep(ep, t, achieved)

    def _guard_silence(self) -> bool:
        """Before free steps: an armed vehicle whose commander streamed and then went
        silent for ``GUARD_SILENCE_S``. At --speed max the demo's commander, descheduled
        after its ARM was accepted, sent no second armed setpoint for ``_guard`` to judge
        before PX4's no-takeoff disarm (10 vehicle s) came. True if it switched."""
        t = self.world.t
        for ep in self.endpoints:
            last = self._sp_last.get(ep.index)
            if ep.armed and last is not None and t - last > GUARD_SILENCE_S:
                self._switch_to_lockstep(ep, t, 1.0 / (t - last))
                return True
        return False

    def _switch_to_lockstep(self, ep: VehicleEndpoint, t: float, achieved: float) -> None:
        p = self.pacing
        rate = float(p.setpoint_rate)
        speed = "max" if p.speed is None else f"{p.speed:g}x"
        self.guard = {
            "switched_to_lockstep_t": round(t, 3),
            "vehicle": ep.index,
            "achieved_hz": round(achieved, 2),
            "asked_hz": rate,
            "speed": speed,
        }
        log.warning(
            "free-running guard: vehicle %d got %.1f Hz of setpoints (vehicle time) while "
            "armed, %g Hz asked, at %s real time: the commander cannot follow; "
            "switching to lockstep (%g s per setpoint) at t = %.2f s",
            ep.index + 1, achieved, rate, speed, 1.0 / rate, t,
        )  # fmt: skip
        p.lockstep = True
        # From arming on: a take-off flown free at max speed while its commander is away
        # is the world running ahead of it again (and PX4's no-takeoff disarm in ms).
        p.strict_from = "armed"
        p.lockstep_dt = 1.0 / rate
        p.lockstep_timeout = GUARD_LOCKSTEP_TIMEOUT
        if p.offboard_timeout is None:
            p.offboard_timeout = 3.0
        # Every vehicle streaming now joins the lockstep from its next setpoint on.
        self._lock_pending.clear()
        self._wait_since = None

    # ------------------------------------------------------------ physics
    def _step(self, n: int, defer_truth: bool = False) -> None:
        """``n`` physics steps; ``defer_truth``: the truth's share of each is taken now and
        recorded at :meth:`_fold_truth` (a lockstep tick, after its telemetry is out)."""
        truth = self.truth
        record = None if truth is None else (truth.defer if defer_truth else truth.update)
        endpoints = self.endpoints

        def after_step(t: float) -> None:
            for ep in endpoints:
                ep.update(t)
            if record is not None:
                record(t)

        # One call: the world's step loop set up once a tick, not once a physics step.
        self.world.step(n, after_step)

    def _fold_truth(self) -> None:
        if self.truth is not None:
            self.truth.fold()

    def _telemetry(self, tick: bool = False, later: list | None = None) -> None:
        """Send what is due; ``tick``: a lockstep tick's state too; ``later``: collect
        the streams no tick waits for there (per endpoint), for :meth:`_telemetry_later`."""
        t = self.world.t
        with self._bundled():
            for ep in self.endpoints:
                if later is None:
                    ep.stream(t)
                else:
                    streams: list = []
                    later.append((ep, streams))
                    ep.stream(t, streams)
                if tick:
                    for link in ep.links[:1]:
                        # Not twice in one datagram when the stream was due anyway.
                        # The state is stamped with its sample time, up to an estimator
                        # period before the tick: SYSTEM_TIME says where the vehicle's
                        # clock stands, so the commander's clock (and the state's age)
                        # follows the ticks, not the estimator's phase.
                        for name in TICK_MESSAGES:
                            if name not in ep.streamed_now:
                                ep.send(link, ep.build(name, link))
                ep.wall_heartbeat()
                ep.poll_services()
            for pub in self.publishers:
                pub.publish(t, bulk=False)
            # The point floods go before the state, on the same socket: a commander that
            # ticks once the vehicle's clock moved has then read this tick's scan too
            # (sent after the state, whether the tick saw it depended on the timing), and
            # it decodes the points while the state is built.
            for pub in self.publishers:
                pub.publish_bulk(ahead=True)

    def _telemetry_later(self, later: list) -> None:
        """The streams a strict tick held back, once its state is out (one datagram a
        link again)."""
        with self._bundled():
            for ep, streams in later:
                ep.send_streamed(streams)

    @contextlib.contextmanager
    def _bundled(self):
        """What is sent inside goes in one datagram per link where it fits
        (sim.sitl.link.MAX_BUNDLE_BYTES): after a lockstep tick the commander wakes once,
        to the state, the attitude and the obstacle poses together, not once a message."""
        links = self._links
        for link in links:
            link.begin_bundle()
        try:
            yield
        finally:
            # Never leave a bundle open: command replies sent outside it go at once.
            for link in links:
                link.flush_bundle()

    def _idle(self) -> None:
        """A round of waiting for setpoints owes the links only its wall-clock duties: the
        world stands still, so no stream (paced in vehicle time) is due and no sensor saw
        anything new. Building the telemetry there anyway cost the simulator about a
        tenth of its CPU in a lockstep flight (several waiting rounds a tick)."""
        for ep in self.endpoints:
            ep.wall_heartbeat()
            ep.poll_services()

    def _free_steps(self) -> tuple[int, float]:
        """(steps to run now, wall seconds until the next one is due) when free running."""
        dt = self.world.dt
        speed = self.pacing.speed
        if speed is None:
            return MAX_STEPS_PER_ROUND, 0.0
        target = self._sim0 + (time.perf_counter() - self._wall0) * speed
        behind = target - self.world.t
        n = int(behind / dt + 1e-9)
        if n <= 0:
            return 0, (dt - behind) / speed
        if n > 10 * MAX_STEPS_PER_ROUND:
            # Too slow to keep up: drop the debt rather than race to catch up.
            self._wall0 = time.perf_counter()
            self._sim0 = self.world.t
            n = MAX_STEPS_PER_ROUND
        return min(n, MAX_STEPS_PER_ROUND), 0.0

    def _lock_tick(self, now: float, strict: bool) -> None:
        """Every live vehicle has sent its setpoint: one lockstep tick."""
        p, st = self.pacing, self.lock
        waited = 0.0 if self._wait_since is None else now - self._wait_since
        cpu = time.process_time()
        timeline = self.timeline
        if timeline is not None:
            timeline.mark("tick")
            points = sum(pub.sent_points for pub in self.publishers)
        n = max(1, round(p.lockstep_dt / self.world.dt))
        if strict and self._last_strict_wall is not None:
            # The real-time factor while the commander flies: tick to tick, stepping
            # included (the wait alone would overstate it).
            st.wall_s += now - self._last_strict_wall
            st.strict_sim_s += n * self.world.dt
            st.wait_s += waited
            st.cpu_s += cpu - self._last_strict_cpu
        if strict and self._wait_since is not None:
            st.max_wait_s = max(st.max_wait_s, waited)
            if waited > p.lockstep_timeout:
                # The lockstep of before would have run free here (at ``speed``, with the
                # commander's last setpoint held): the run would have changed with load.
                st.stalls += 1
                st.stall_wall_s += waited
                if waited >= STALL_LOG_S:
                    log.warning(
                        "lockstep: waited %.2f s wall for setpoints at t = %.3f s "
                        "(world held still)", waited, self.world.t,
                    )  # fmt: skip
        self._lock_pending.clear()
        self._last_strict_wall = now if strict else None
        self._last_strict_cpu = cpu
        # The truth of these steps (~0.13 ms a tick) is recorded once the telemetry is
        # out, while the commander computes: the commander waits for nothing it needs.
        self._step(n, defer_truth=True)
        if timeline is not None:
            timeline.mark("stepped")
        st.steps += 1
        st.strict_steps += int(strict)
        st.sim_s += n * self.world.dt
        # In offboard control the commander waits for this state: what it does not read
        # in its tick goes after it.
        later: list | None = [] if strict else None
        self._telemetry(tick=True, later=later)
        if timeline is not None:
            if sum(pub.sent_points for pub in self.publishers) != points:
                timeline.mark("scan")
            timeline.mark("sent", max(link.tx_ns for link in self._links))
        if later:
            self._telemetry_later(later)
        self._fold_truth()
        self._resync()
        # The world now waits for the next setpoints (measured from here: the commander's
        # processing of this tick is part of each wait).
        self._wait_since = time.perf_counter()
        self._spin_until = self._wait_since + self.pacing.busy_poll_bound
        self.poll(0.0)
        if timeline is not None:
            timeline.mark("idle")

    def _standstill_time(self, now: float) -> None:
        """While the world waits, SYSTEM_TIME with the unchanged vehicle time every
        ``STANDSTILL_TIME_S`` wall: a commander that paused reads, when it resumes, that
        the vehicle's clock stood still, rather than extrapolating its clock over the
        pause (bridge.clock steps back to it)."""
        waited = now - (self._wait_since or now)
        if waited < STANDSTILL_TIME_S or now - self._standstill_sent < STANDSTILL_TIME_S:
            return  # the commander's usual turn-around (a few ms) needs no word
        self._standstill_sent = now
        for ep in self.endpoints:
            for link in ep.links[:1]:
                ep.send(link, ep.build("SYSTEM_TIME", link))

    def _fall_back(self, i: int, silent: float) -> None:
        """A vehicle in offboard control sent nothing for ``offboard_timeout``: run free."""
        self._fallen.add(i)
        st = self.lock
        st.fallbacks += 1
        st.fallback_t.append(self.world.t)
        if self._wait_since is not None:
            st.max_wait_s = max(st.max_wait_s, time.perf_counter() - self._wait_since)
        log.warning(
            "lockstep: no setpoint from vehicle %d in offboard control for %.1f s wall "
            "(t = %.3f s): running free at %s so that its offboard-loss failsafe acts",
            i + 1, silent, self.world.t,
            "max speed" if self.pacing.speed is None else f"{self.pacing.speed:g}x",
        )  # fmt: skip
        self._wait_since = None
        self._last_strict_wall = None

    def _resync(self) -> None:
        self._wall0 = time.perf_counter()
        self._sim0 = self.world.t

    def round(self) -> None:
        """One pass: network, physics, telemetry."""
        self.rounds += 1
        p = self.pacing
        if p.lockstep:
            now = time.perf_counter()
            strict = {ep.index for ep in self.endpoints if self._strict(ep)}
            live = set()
            for i, w in self._lock_last.items():
                limit = p.strict_timeout if i in strict else p.lockstep_timeout
                if now - w < limit:
                    live.add(i)
                elif i in strict and i not in self._fallen:
                    self._fall_back(i, now - w)
            if live:
                if live <= self._lock_pending:
                    self._lock_tick(now, bool(live & strict))
                else:
                    if self._wait_since is None:
                        self._wait_since = now
                    if live & strict:
                        self._standstill_time(now)
                    self._idle()
                    self.poll(WAIT_POLL_S)
                return
            self._wait_since = None
            self._last_strict_wall = None
        if p.guarded and self._guard_silence():
            return
        n, wait = self._free_steps()
        if n:
            self._step(n)
            self._telemetry()
            self.poll(0.0)
        else:
            self._telemetry()
            self.poll(min(wait, 0.01))

    def run(
        self, duration: float | None = None, wall_timeout: float | None = None, should_stop=None
    ) -> None:
        """Run until ``duration`` simulated seconds, ``wall_timeout``, or ``should_stop()``."""
        wall_end = None if wall_timeout is None else time.perf_counter() + wall_timeout
        self._resync()
        while not self.stopped:
            if duration is not None and self.world.t >= duration:
                break
            if wall_end is not None and time.perf_counter() > wall_end:
                log.info("wall timeout reached")
                break
            if should_stop is not None and should_stop():
                break
            self.round()

    def stats(self) -> dict:
        p = self.pacing
        out = {
            "t": round(self.world.t, 4),
            "rounds": self.rounds,
            "handler_errors": self.handler_errors,
            "pacing": {
                "lockstep": p.lockstep,
                "speed": p.speed,
                "lockstep_dt": p.lockstep_dt,
                "lockstep_timeout": p.lockstep_timeout,
                "offboard_timeout": p.strict_timeout if p.lockstep else p.offboard_timeout,
                "setpoint_rate": p.setpoint_rate,
                "strict_from": p.strict_from,
                "guard": self.guard,
            },
            "lockstep": self.lock.as_dict(),
            "busy_poll": {
                "mode": p.busy_poll,
                "enabled": self.busy.enabled,
                **self.busy.stats.as_dict(),
            },  # fmt: skip
            "vehicles": [],
        }
        for ep in self.endpoints:
            d = ep.describe()
            d["links"] = {
                link.name: {
                    "datagrams": link.stats.datagrams,
                    "frames": link.stats.frames,
                    "bad_data": link.stats.bad_data,
                    "truncated": link.stats.truncated,
                    "rejected_signature": link.stats.rejected_signature,
                    "sent": link.stats.sent,
                    "send_errors": link.stats.send_errors,
                    "signing": dict(link.signing.counters),
                }
                for link in ep.links
            }
            d["wrong_target"] = ep.stats.wrong_target
            d["commands"] = ep.stats.commands
            d["command_errors"] = ep.stats.command_errors
            out["vehicles"].append(d)
        return out

    def pacing_summary(self) -> str:
        """One line on how the clock ran (the sim's log says it at exit)."""
        p, st = self.pacing, self.lock
        parts = []
        if self.guard is not None:
            g = self.guard
            parts.append(
                f"free-running guard switched to lockstep at t = {g['switched_to_lockstep_t']} s "
                f"(vehicle {g['vehicle'] + 1}: {g['achieved_hz']} Hz of {g['asked_hz']:g} "
                f"asked at {g['speed']})"
            )
        if p.lockstep:
            rtf = st.strict_sim_s / st.wall_s if st.wall_s > 0 else float("nan")
            parts.append(
                f"lockstep: {st.steps} ticks ({st.strict_steps} in offboard control, "
                f"{rtf:.1f}x real time there), {st.stalls} stalls > {p.lockstep_timeout:g} s "
                f"totalling {st.stall_wall_s:.2f} s wall (longest wait {st.max_wait_s:.2f} s), "
                f"{st.fallbacks} fallbacks to free running after {p.strict_timeout:g} s"
            )
        else:
            speed = "max" if p.speed is None else f"{p.speed:g}x"
            parts.append(f"free-running at {speed}")
        return "; ".join(parts)

    def close(self) -> None:
        if self.timeline is not None:
            self.timeline.write()
        for ep in self.endpoints:
            for link in ep.links:
                link.close()
