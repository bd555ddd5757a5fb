"""The control loop: state in, F(p, t) from flightvf, a velocity setpoint out, on the vehicle clock.

Two layers:

- :class:`FieldController` / :class:`JointFieldController` -- the pure per-tick
  computation (what ``bench/bench_commander.py`` times): world position and
  obstacle points in, a finite velocity (+ optional acceleration
  feed-forward dF/dt along the flow) out, or an error naming the inputs.
- :class:`Commander` -- the process: links, the PX4/ArduPilot flows, the tick
  paced by the vehicle's clock, the holds of a degraded link, landing on the
  way out (by default the safe landing of ``bridge/mission.py``'s docstring: fly
  the field until clear, descend in offboard with the avoidance on, then land),
  logs.

Holds (zero velocity, said once when they start and when they end):

- vehicle state older than ``link.state_timeout`` vehicle seconds;
- obstacle data older than ``obstacles.hold_after`` (after ``coast_after``
  the tracks coast: they are extrapolated and the commander says so);
- a field evaluation that raised or returned a non-finite value (its inputs
  are saved to the run directory).
"""

from __future__ import annotations

import math
import select
import signal
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.action import (
    COPTER_GUIDED,
    PX4_MAIN_OFFBOARD,
    Action,
    VehicleRefused,
)
from bridge.connection import (
    PX4,
    Link,
    LinkError,
    VehicleIdentity,
    wait_heartbeat,
)
from bridge.logs import RunLog
from bridge.mission import Mission, VehicleSpec
from bridge.obstacles import CloudObstacles, MavlinkObstacles, NoObstacles, StaticObstacles
from bridge.offboard import Offboard, Setpoint
from bridge.telemetry import Telemetry
from flightvf.curves import Curve
from flightvf.multirobot import JointCurve, LiftedObstacle, MultiRobotSystem
from flightvf.outer_loop import (
    LapCounter,
    LoopOutput,
    OuterLoop,
    OuterLoopConfig,
    accel_along_flow,
    clamp_norm,
    geofence,
    lift,
)
from flightvf.params import FieldParams
from flightvf.safe_field import safe_blend_one
from flightvf.smooth_distance import smooth_distance

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2  # bad command line or mission file
EXIT_LINK = 3  # no vehicle, or the link was lost
EXIT_REFUSED = 4  # the vehicle refused a step (arm, mode, takeoff)
EXIT_LANDING = 5  # landing was commanded but not confirmed

PROGRESS_EVERY = 10.0  # vehicle s between progress lines


TickOutput = LoopOutput  # one vehicle's result of one tick (flightvf.outer_loop)


@dataclass
class Clearance:
    """One vehicle's landing field: the velocity (n,) and what the clear test saw."""

    velocity: np.ndarray
    B: float
    dD_dt: float
    Theta: float


def landing_field(
    p: np.ndarray,
    points: np.ndarray,
    velocities: np.ndarray,
    params: FieldParams,
    nominal: np.ndarray,
) -> Clearance:
    """The safe field (32) with a nominal field ``nominal`` instead of Φ (n-D, constant).

    F = Θ·nominal + (1 − Θ)·Ψ^h with Θ1 from B, Θ2 = sat(k_B·C^h(p, nominal, t)):
    Theorem 1's argument uses nothing of Φ but that Θ2 > 0 only where C^h(p, Φ, t) > 0,
    so the set B >= 0 stays forward invariant for ṗ = F with any nominal, e.g. "stay
    here" (0) or "go down". ``dD_dt`` is ∂D^h/∂t = C^h(p, 0, t).
    """
    p = np.asarray(p, dtype=float)
    nominal = np.asarray(nominal, dtype=float)
    if len(points) == 0:
        return Clearance(nominal.copy(), math.inf, 0.0, 1.0)
    sd = smooth_distance(p, points, params.h, velocities)
    D_h, grad, dD = float(sd.D_h), np.asarray(sd.grad, dtype=float), float(sd.dD_dt)
    F, B, _, _, _, theta, _ = safe_blend_one(nominal, D_h, grad, dD, params.skew(len(p)), params)
    return Clearance(np.asarray(F, dtype=float), B, dD, theta)


def _finite(*arrays: np.ndarray | float | None) -> bool:
    return all(a is None or bool(np.all(np.isfinite(a))) for a in arrays)


def _absolute(path: str) -> str:
    """An absolute path for the summary, so that ``plot`` finds the mission from anywhere."""
    from pathlib import Path

    p = Path(path)
    return str(p.resolve()) if p.exists() else path


def loop_config(mission: Mission) -> OuterLoopConfig:
    """The mission's outer-loop settings (flightvf.outer_loop), the one translation."""
    return OuterLoopConfig(
        dimension=mission.dimension,
        max_speed=float(mission.max_speed),
        altitude=float(mission.altitude),
        accel_feedforward=bool(mission.accel_feedforward),
        geofence=mission.geofence,
    )


class FieldController(OuterLoop):
    """The mission's outer loop for one vehicle: F(p, t) to a bounded, finite setpoint."""

    def __init__(
        self,
        mission: Mission,
        *,
        curve: Curve | None = None,
        reverse: bool | None = None,
    ) -> None:
        super().__init__(
            curve if curve is not None else mission.curve,
            mission.params,
            loop_config(mission),
            method=mission.method,
            reverse=mission.reverse if reverse is None else reverse,
        )
        self.m = mission
        self.n = mission.dimension

    def compute(
        self, t: float, pos: np.ndarray, points: np.ndarray, velocities: np.ndarray
    ) -> TickOutput:
        return self.step(t, pos, points, velocities)


class _PointsHolder:
    """The tracker's latest estimate as a LiftedObstacle source (``sample(t)``)."""

    def __init__(self) -> None:
        self.points = np.zeros((0, 3))
        self.velocities = np.zeros((0, 3))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.points, self.velocities


class JointFieldController:
    """One configuration-space field for k vehicles (flightvf.multirobot); per-vehicle setpoints."""

    def __init__(self, mission: Mission) -> None:
        self.m = mission
        self.n = mission.dimension
        self.k = len(mission.vehicles)
        curves = [v.curve if v.curve is not None else mission.curve for v in mission.vehicles]
        dirs = [-1.0 if v.reverse else 1.0 for v in mission.vehicles]
        phases = [v.phase for v in mission.vehicles]
        self.curve = JointCurve(curves, phases=phases, directions=dirs)
        rho = float(mission.separation)
        self.holder = _PointsHolder()
        self.free = MultiRobotSystem(self.curve, rho, mission.params)
        self.with_obstacles = MultiRobotSystem(
            self.curve, rho, mission.params, obstacles=[LiftedObstacle(self.holder)]
        )
        self.config = loop_config(mission)
        self.laps = LapCounter()  # also keeps s_prev, the last finite s* (warm start)

    def compute(
        self, t: float, positions: np.ndarray, points: np.ndarray, velocities: np.ndarray
    ) -> list[TickOutput]:
        n, k = self.n, self.k
        P = np.asarray(positions, dtype=float)[:, :n]
        try:
            if len(points):
                self.holder.points, self.holder.velocities = points, velocities
                system = self.with_obstacles
            else:
                system = self.free
            ft = system.joint_field(P, t, s_prev=self.laps.s_prev, terms=True)
            F = np.asarray(ft.F, dtype=float)
            if not _finite(F):
                raise FloatingPointError(f"joint F is not finite: {F!r}")
            accel = None
            if self.m.accel_feedforward:

                def joint(q: np.ndarray, tq: float, pts: np.ndarray) -> np.ndarray:
                    if len(pts):
                        self.holder.points = pts
                    return system.joint_field(q, tq, s_prev=self.laps.s_prev)

                q0 = system.space.stack(P)
                accel = system.space.unstack(
                    accel_along_flow(joint, q0, t, F, points, velocities, self.config.dfdt_step)
                )
                if not _finite(accel):
                    raise FloatingPointError(f"joint dF/dt is not finite: {accel!r}")
        except Exception as exc:  # noqa: BLE001
            return [TickOutput(None, error=f"{type(exc).__name__}: {exc}") for _ in range(k)]
        self.laps.update(float(np.asarray(ft.s_star)))
        out = []
        Fk = system.space.unstack(F)
        for i in range(k):
            v, saturated = lift(Fk[i], positions[i], self.config)
            a3 = None
            if accel is not None:
                a3 = np.zeros(3)
                a3[:n] = accel[i]
            v, a3 = geofence(positions[i], v, self.config.geofence, 3, a3)
            out.append(TickOutput(v, a3, Fk[i], ft, saturated))
        return out


# ---------------------------------------------------------------------------
# The process
# ---------------------------------------------------------------------------


class Interrupted(Exception):
    """SIGINT/SIGTERM while a step was waiting."""


@dataclass
class VehicleSession:
    """Everything about one vehicle on one link."""

    spec: VehicleSpec
    link: Link
    ident: VehicleIdentity | None = None
    tel: Telemetry | None = None
    action: Action | None = None
    offboard: Offboard | None = None
    streaming: bool = False
    last_stream_t: float = -math.inf
    last_stream_wall: float = -math.inf
    ground_z: float = 0.0
    yaw: float = 0.0
    airborne: bool = False
    reentries: int = 0  # OFFBOARD re-engagements after a failsafe hold
    pilot: bool = False  # a pilot took over: we do not land it

    @property
    def name(self) -> str:
        sysid = self.ident.system_id if self.ident is not None else self.spec.system_id
        return f"vehicle {sysid}"


@dataclass
class Options:
    """Command-line settings of one run."""

    connect: str = "udpin:0.0.0.0:14540"
    autopilot: str | None = None  # override the heartbeat's flavour
    rate: float = 50.0
    signing_key: bytes | None = None
    allow_unsigned: bool = False
    log_dir: str | None = None
    quiet: bool = False


@dataclass
class _HoldState:
    reason: str | None = None
    since_wall: float = 0.0
    since_t: float = 0.0
    count: int = 0
    total_s: float = 0.0
    by_kind: dict = field(default_factory=dict)


class Commander:
    """Runs one mission; :meth:`run` returns the process exit code."""

    def __init__(self, mission: Mission, opts: Options) -> None:
        self.m = mission
        self.o = opts
        self.log = RunLog(opts.log_dir, echo=not opts.quiet)
        self.sessions: list[VehicleSession] = []
        self.stop_reason: str | None = None
        self._interruptible = False
        self._next_hb = 0.0
        self.hold = _HoldState()
        self.coasting = False
        self.ticks = 0
        self.missed = 0
        self.compute_ms: list[float] = []
        self.field_errors = 0
        self.min_B = math.inf
        self.min_Dh = math.inf
        self.path_errors: list[tuple[float, float]] = []
        self.laps = 0.0
        self.outcome = "not started"
        self.landing_phase: str | None = None  # "clear" | "descend" during safe_landing
        self.hurry = False  # a second signal: skip the safe landing
        self.landing_report: dict = {}
        self.follow_t0: float | None = None
        self.follow_t1: float | None = None
        self.follow_wall0: float | None = None
        self.follow_wall1: float | None = None
        self.obstacles = self._make_obstacles()
        if len(mission.vehicles) > 1:
            self.joint: JointFieldController | None = JointFieldController(mission)
            self.controllers: list[FieldController] = []
        else:
            self.joint = None
            spec = mission.vehicles[0]
            self.controllers = [FieldController(mission, curve=spec.curve, reverse=spec.reverse)]

    # ---- helpers --------------------------------------------------------------------
    def say(self, text: str) -> None:
        t = None
        if self.sessions and self.sessions[0].tel is not None and self.sessions[0].tel.clock.valid:
            t = self.sessions[0].tel.clock.now()
        self.log.say(text, t)

    def _make_obstacles(self):
        m = self.m
        if m.obstacle_source == "none":
            return NoObstacles(m.dimension)
        if m.obstacle_source == "static":
            return StaticObstacles(m.static_obstacles, m.dimension)
        if m.obstacle_source in ("lidar", "depth"):
            # anonymous range returns: no scenario obstacle is known in advance
            return CloudObstacles(
                m.dimension,
                system_id=m.obstacle_system_id,
                tracker=m.tracker,
                keep_tracks=3.0 * m.hold_after,
            )
        if not m.scenario.obstacles:
            # Nothing to observe: do not wait for data that will never come.
            return NoObstacles(m.dimension)
        return MavlinkObstacles(
            m.dimension,
            m.scenario.obstacles,
            system_id=m.obstacle_system_id,
            tracker=m.tracker,
            keep_tracks=3.0 * m.hold_after,
            use=m.obstacle_use,
            max_rate=m.obstacle_max_rate,
        )

    @property
    def clock(self):
        return self.sessions[0].tel.clock

    def _signal(self, signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if self.stop_reason is None:
            self.stop_reason = name
            self.log.say(f"{name}: ending the mission, landing")
        elif self.landing_phase is not None and not self.hurry:
            self.hurry = True
            self.log.say(f"{name} again: landing at once, where the vehicle is")
        else:
            self.log.say(f"{name} again: landing is already under way")

    def spin(self, dt: float) -> None:
        """Wait up to ``dt`` wall seconds: read every link, keep heartbeats and setpoint streams."""
        fds = [s.link.conn.fd for s in self.sessions if s.link.conn.fd is not None]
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
        period = 1.0 / self.o.rate
        for s in self.sessions:
            if not s.streaming or s.offboard is None:
                continue
            # At the rate on the vehicle clock, and never slower than that in wall time:
            # a lockstep simulator advances only when setpoints arrive, so waiting for its
            # clock to move would stop both.
            valid = s.tel is not None and s.tel.clock.valid
            t = s.tel.clock.now() if valid else 0.0
            if (valid and t - s.last_stream_t >= period) or now - s.last_stream_wall >= period:
                s.offboard.hold(t, s.yaw)
                s.last_stream_t = t
                s.last_stream_wall = now
        if self._interruptible and self.stop_reason is not None:
            raise Interrupted(self.stop_reason)

    # ---- phases ---------------------------------------------------------------------
    def connect(self) -> None:
        for spec in self.m.vehicles:
            conn = spec.connect or self.o.connect
            if len(self.m.vehicles) > 1 and spec.connect is None:
                raise LinkError(
                    f"vehicles with several entries need a connect string each ({conn})"
                )
            link = Link(
                conn,
                key=self.o.signing_key,
                allow_unsigned=self.o.allow_unsigned,
                tlog_path=self.log.tlog_path(spec.system_id),
            )
            s = VehicleSession(spec=spec, link=link)
            self.sessions.append(s)
            if isinstance(self.obstacles, (MavlinkObstacles, CloudObstacles)):
                self.obstacles.attach(link, spec.origin)
        for s in self.sessions:
            self.say(f"{s.name}: waiting for a heartbeat on {s.link.connect}")
            s.ident = wait_heartbeat(
                s.link,
                self.m.heartbeat_timeout,
                system_id=None if s.spec.any_system else s.spec.system_id,
                flavour=self.o.autopilot,
                keepalive=lambda: self._check_stop(),
            )
            s.tel = Telemetry(s.link, s.ident.system_id, s.ident.flavour)
            s.tel.on_statustext = self._statustext
            s.action = Action(s.link, s.tel, self.spin, self.say)
            s.offboard = Offboard(s.link, s.ident.system_id, 1, self.m.max_speed)
            self.say(
                f"{s.name}: {s.ident.flavour.upper()} autopilot, system {s.ident.system_id}"
                + (" (flavour forced)" if self.o.autopilot else "")
            )
            self._request_streams(s)

    def _check_stop(self) -> None:
        if self.stop_reason is not None:
            raise Interrupted(self.stop_reason)

    def _statustext(self, sysid: int, severity: int, text: str) -> None:
        self.say(f"vehicle {sysid} says: {text}")

    def _request_streams(self, s: VehicleSession) -> None:
        """Ask for telemetry at the rates the loop needs (SET_MESSAGE_INTERVAL, best effort)."""
        mav = s.link.mav
        rates = {
            mav_id: hz
            for mav_id, hz in (
                (32, max(self.o.rate, 50.0)),  # LOCAL_POSITION_NED
                (30, 20.0),  # ATTITUDE
                (245, 5.0),  # EXTENDED_SYS_STATE
                (1, 2.0),  # SYS_STATUS
                (33, 5.0),  # GLOBAL_POSITION_INT
            )
        }
        for msg_id, hz in rates.items():
            mav.command_long_send(
                s.ident.system_id, 1, 511, 0, float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0
            )  # MAV_CMD_SET_MESSAGE_INTERVAL
        mav.command_long_send(
            s.ident.system_id, 1, 512, 0, 242.0, 0, 0, 0, 0, 0, 0
        )  # HOME_POSITION

    def prepare(self, s: VehicleSession) -> None:
        """Ready, armed, airborne at the takeoff altitude, in the offboard/guided mode."""
        a, tel = s.action, s.tel
        if s.ident.flavour == PX4:
            # Zero-velocity setpoints from the start: harmless before OFFBOARD, the proof of
            # life PX4 wants, and what keeps a lockstep simulator's clock (and pre-arm) going.
            s.streaming = True
        self.say(f"{s.name}: waiting for a position and pre-arm checks")
        a.wait_ready(self.m.ready_timeout)
        s.ground_z = float(tel.state.pos[2])
        s.yaw = tel.yaw if tel.yaw is not None else 0.0
        alt = self.m.takeoff_altitude
        flying = tel.armed and not tel.landed and (tel.relative_alt or 0.0) > 0.3
        if flying:
            # Taken over in the air (e.g. after a restart of the commander): no arm, no takeoff.
            s.ground_z -= float(tel.relative_alt)
            s.airborne = True
            self.say(f"{s.name}: already armed and flying at {tel.relative_alt:.2f} m")
        if s.ident.flavour == PX4:
            s.streaming = True
            t0 = tel.clock.now()
            self.say(f"{s.name}: streaming setpoints (offboard proof of life) for > 1 s")
            a.wait_until("setpoint stream", lambda: tel.clock.now() - t0 > 1.2, 5.0)
            if not flying:
                self.say(f"{s.name}: arming")
                a.arm()
                s.airborne = True
                self.say(f"{s.name}: taking off to {alt:.2f} m")
                a.takeoff(alt, s.ground_z)
            self.say(f"{s.name}: switching to OFFBOARD")
            a.set_mode_px4(PX4_MAIN_OFFBOARD)
        else:
            self.say(f"{s.name}: switching to GUIDED")
            a.set_mode_ardupilot(COPTER_GUIDED)
            if not flying:
                self.say(f"{s.name}: arming")
                a.arm()
                s.airborne = True
                self.say(f"{s.name}: taking off to {alt:.2f} m")
                a.takeoff(alt, s.ground_z)
            s.streaming = True
        if tel.yaw is not None:
            s.yaw = tel.yaw

    def _in_control_mode(self, s: VehicleSession) -> bool:
        cm = s.tel.custom_mode
        if s.ident.flavour == PX4:
            return ((cm >> 16) & 0xFF) == PX4_MAIN_OFFBOARD
        return cm == COPTER_GUIDED

    def follow(self) -> None:
        """The control loop, until duration/laps, a signal, or the vehicle leaves our mode."""
        m = self.m
        period = 1.0 / self.o.rate
        clock = self.clock
        self.follow_t0 = clock.now()
        self.follow_wall0 = time.monotonic()
        self.follow_cpu0 = time.process_time()
        for s in self.sessions:
            s.streaming = False  # the loop sends the setpoints now
        self.say(
            f"following the field ({m.method}, {m.dimension}-D, "
            f"{self.o.rate:g} Hz on the vehicle clock"
            + (f", {m.duration:g} s" if m.duration else "")
            + (f", {m.laps:g} laps" if m.laps else "")
            + ")"
        )
        next_t = clock.now()
        last_tick_wall = time.monotonic()
        next_report = self.follow_t0 + PROGRESS_EVERY
        while True:
            if self.stop_reason is not None:
                self.outcome = f"interrupted ({self.stop_reason})"
                break
            now_t = clock.now()
            elapsed = now_t - self.follow_t0
            if m.duration is not None and elapsed >= m.duration:
                self.outcome = "completed (duration)"
                break
            if m.laps is not None and self.laps >= m.laps:
                self.outcome = "completed (laps)"
                break
            left = [s for s in self.sessions if not self._in_control_mode(s)]
            if left:
                if self._regain(left[0]):
                    next_t = clock.now()
                    continue
                break
            lost = [s for s in self.sessions if s.tel.last_heartbeat_wall is not None
                    and time.monotonic() - s.tel.last_heartbeat_wall > m.lost_after]  # fmt: skip
            if lost:
                self.outcome = f"link lost ({lost[0].name})"
                self.say(f"{lost[0].name}: nothing heard for {m.lost_after:g} s: link lost")
                raise LinkError(self.outcome)
            # Pace on the vehicle clock; tick at least at real-time rate (lockstep simulators).
            while clock.now() < next_t and time.monotonic() - last_tick_wall < period:
                remaining = clock.wall_for(next_t - clock.now())
                # Sleep only when it is worth a trip through the scheduler.
                self.spin(min(remaining, 0.002) if remaining > 0.0005 else 0.0)
            self.spin(0.0)
            self.tick()
            last_tick_wall = time.monotonic()
            if clock.now() >= next_report:
                self._progress()
                next_report += PROGRESS_EVERY
            next_t += period
            behind = clock.now() - next_t
            if behind > period:
                # Late: count the ticks that never went out and send the next one now.
                self.missed += int(behind / period)
                next_t = clock.now()
        self.follow_t1 = clock.now()
        self.follow_ticks = self.ticks
        self.follow_wall1 = time.monotonic()
        self.follow_cpu1 = time.process_time()
        if self.missed > 0.05 * max(self.ticks, 1):
            self.say(
                f"WARNING: {self.missed} ticks missed against {self.ticks} sent: the commander "
                f"could not keep {self.o.rate:g} Hz at {clock.rate:.1f} x real time; lower "
                "--rate or the simulator's speed (late setpoints cost safety margin)"
            )
        if self.hold.reason is not None:
            self._end_hold()

    def _regain(self, s: VehicleSession) -> bool:
        """The vehicle left OFFBOARD/GUIDED during the mission: re-engage, or end the mission.

        PX4's offboard-loss failsafe parks the vehicle in AUTO.LOITER (and lands it a
        few seconds later): once the link is back we stream setpoints for > 1 s and
        switch to OFFBOARD again (3 times at most). A manual mode means a pilot took
        over: the mission ends and the vehicle is left to the pilot. Anything else
        (LAND, RTL, ...) ends the mission and the landing phase follows.
        """
        mode = s.tel.mode
        ours = "OFFBOARD" if s.ident.flavour == PX4 else "GUIDED"
        manual = {"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "STABILIZE", "ALT_HOLD",
                  "LOITER"}  # fmt: skip
        if mode in manual:
            s.pilot = True
            self.outcome = f"pilot took over ({s.name} in {mode})"
            self.say(f"{s.name} switched to {mode}: a pilot has it, ending the mission")
            return False
        if s.ident.flavour == PX4 and mode == "AUTO.LOITER" and s.tel.armed and s.reentries < 3:
            s.reentries += 1
            self.say(f"{s.name} is in {mode} (failsafe hold): re-entering {ours} "
                     f"({s.reentries}/3)")  # fmt: skip
            for v in self.sessions:
                v.streaming = True
            try:
                t0 = s.tel.clock.now()
                s.action.wait_until("setpoint stream", lambda: s.tel.clock.now() - t0 > 1.2, 5.0)
                s.action.set_mode_px4(PX4_MAIN_OFFBOARD)
                self.say(f"{s.name}: back in {ours}")
                return True
            except VehicleRefused as exc:
                self.say(f"{s.name}: could not re-enter {ours}: {exc}")
            finally:
                for v in self.sessions:
                    v.streaming = False
        self.outcome = f"vehicle left control ({s.name} in {mode})"
        self.say(f"{s.name} left {ours} (now {mode}): ending the mission")
        return False

    def _progress(self) -> None:
        elapsed = self.clock.now() - self.follow_t0
        c = self.compute_ms[-500:]
        self.say(
            f"progress: {elapsed:.0f} s, {self.laps:.2f} laps, {self.ticks} ticks "
            f"({self.missed} missed), min B {self.min_B:.4g}, holds {self.hold.count}, "
            f"tick {np.median(c):.2f} ms"
        )

    def _start_hold(self, reason: str, kind: str) -> None:
        if self.hold.reason is not None and self.hold.by_kind.get("_current") == kind:
            return
        if self.hold.reason is not None:
            self._end_hold(quiet=True)
        self.hold.reason = reason
        self.hold.since_wall = time.monotonic()
        self.hold.since_t = self.clock.now()
        self.hold.count += 1
        self.hold.by_kind["_current"] = kind
        self.hold.by_kind[kind] = self.hold.by_kind.get(kind, 0) + 1
        self.say(f"HOLD: {reason}")

    def _end_hold(self, quiet: bool = False) -> None:
        dt = max(self.clock.now() - self.hold.since_t, 0.0)
        self.hold.total_s += dt
        if not quiet:
            self.say(f"RESUME after {dt:.2f} s of hold ({self.hold.reason})")
        self.hold.reason = None
        self.hold.by_kind.pop("_current", None)

    def tick(self) -> None:
        """One control tick for every vehicle."""
        m = self.m
        wall0 = time.perf_counter()
        t_now = self.clock.now()
        t_field = t_now if m.time_origin == "vehicle" else t_now - self.follow_t0
        ages = [s.tel.state_age() for s in self.sessions]
        pts, vel, obs_age = self.obstacles.estimate(t_now)
        reason = kind = None
        worst = int(np.argmax(ages))
        if ages[worst] > m.state_timeout:
            kind = "state"
            reason = (f"{self.sessions[worst].name} state is {ages[worst]:.2f} s old "
                      f"(> {m.state_timeout:g} s): commanding zero velocity")  # fmt: skip
        elif self.obstacles.expected and obs_age > m.hold_after:
            kind = "obstacles"
            reason = (
                "no obstacle data yet" if math.isinf(obs_age)
                else f"obstacle data is {obs_age:.2f} s old (> {m.hold_after:g} s): "
                "not flying blind"
            )  # fmt: skip
        if self.obstacles.expected and math.isfinite(obs_age):
            coasting = obs_age > m.coast_after
            if coasting and not self.coasting:
                self.say(f"obstacle data {obs_age:.2f} s old: tracks coasting (predicted)")
            elif not coasting and self.coasting:
                self.say("obstacle data fresh again")
            self.coasting = coasting
        outs: list[TickOutput | None] = [None] * len(self.sessions)
        if reason is None:
            positions = np.array([s.tel.state.pos for s in self.sessions])
            if self.joint is not None:
                outs = self.joint.compute(t_field, positions, pts, vel)
                self.laps = self.joint.laps.count
            else:
                outs = [self.controllers[0].compute(t_field, positions[0], pts, vel)]
                self.laps = self.controllers[0].laps.count
            err = next((o.error for o in outs if o.error), None)
            if err is not None:
                self.field_errors += 1
                name = self.log.field_error(positions, t_field, pts, vel, err)
                kind = "field"
                reason = f"field error {err} (inputs saved to {name}): commanding zero velocity"
        if reason is not None:
            self._start_hold(reason, kind)
        elif self.hold.reason is not None:
            self._end_hold()
        compute = (time.perf_counter() - wall0) * 1e3
        self.compute_ms.append(compute)
        self.ticks += 1
        for i, s in enumerate(self.sessions):
            out = outs[i]
            st = s.tel.state
            if reason is None and out is not None and out.velocity is not None:
                v = out.velocity
                if m.yaw == "velocity" and float(np.hypot(v[0], v[1])) > 0.2:
                    s.yaw = math.atan2(v[1], v[0])
                sent = s.offboard.send(Setpoint(v, s.yaw, out.accel), t_now)
            else:
                sent = s.offboard.hold(t_now, s.yaw)
            row = {
                "t": t_now,
                "wall": time.time(),
                "vehicle": s.spec.system_id,
                "obstacle_age": obs_age,
                "n_obstacles": len(pts),
                "state_age": ages[i],
                "compute_ms": compute,
                "latency_ms": ages[i] * 1e3 + compute,
                "mode": "hold" if reason is not None else "follow",
                "reason": kind or "",
                "laps": self.laps,
                "cmd_vx": sent.velocity[0],
                "cmd_vy": sent.velocity[1],
                "cmd_vz": sent.velocity[2],
            }
            if st is not None:
                row.update(px=st.pos[0], py=st.pos[1], pz=st.pos[2],
                           vx=st.vel[0], vy=st.vel[1], vz=st.vel[2])  # fmt: skip
            if out is not None and out.terms is not None:
                ft = out.terms
                F = np.zeros(3)
                F[: len(out.F)] = out.F
                B = float(np.asarray(ft.B))
                row.update(
                    Fx=F[0], Fy=F[1], Fz=F[2], Theta=float(np.asarray(ft.Theta)), B=B,
                    D_h=float(np.asarray(ft.D_h)), s_star=float(np.asarray(ft.s_star)),
                    curve_distance=float(np.asarray(ft.curve_distance)),
                )  # fmt: skip
                if math.isfinite(B):
                    self.min_B = min(self.min_B, B)
                    self.min_Dh = min(self.min_Dh, float(np.asarray(ft.D_h)))
                self.path_errors.append((t_now, float(np.asarray(ft.curve_distance))))
            self.log.tick(row)

    # ---- safe landing (bridge/mission.py, "Landing") ----------------------------------
    def _clearance(self, s: VehicleSession, pts, vel, nominal=None) -> tuple[Clearance, bool]:
        """The landing field at the vehicle and whether it is clear to go down."""
        m = self.m
        n = m.dimension
        pos = s.tel.state.pos
        nom = np.zeros(n) if nominal is None else nominal
        c = landing_field(pos[:n], pts, vel, m.params, nom)
        height = float(pos[2]) - s.ground_z
        T = max(height - m.handover_height, 0.0) / m.descent_speed + m.landing_horizon
        b0 = m.params.B_in0
        clear = c.B >= b0 and c.B + T * min(c.dD_dt, 0.0) >= b0
        return c, clear

    def _obstacles_now(self, t: float):
        pts, vel, age = self.obstacles.estimate(t)
        blind = self.obstacles.expected and age > self.m.hold_after
        return pts, vel, blind

    def _descent_tick(self, forced: bool, done: set) -> None:
        """One tick of the offboard descent with the obstacle field on, every vehicle."""
        m = self.m
        n = m.dimension
        t_now = self.clock.now()
        wall0 = time.perf_counter()
        pts, vel, blind = self._obstacles_now(t_now)
        for s in self.sessions:
            st = s.tel.state
            age = s.tel.state_age()
            if st is None or age > m.state_timeout:
                sent = s.offboard.hold(t_now, s.yaw)
                self.log.tick({"t": t_now, "wall": time.time(), "vehicle": s.spec.system_id,
                               "mode": "land", "reason": "state", "state_age": age,
                               "cmd_vx": 0.0, "cmd_vy": 0.0, "cmd_vz": 0.0})  # fmt: skip
                continue
            height = float(st.pos[2]) - s.ground_z
            if height <= m.handover_height:
                done.add(id(s))
            c, clear = self._clearance(s, pts, vel)
            down = id(s) not in done and (forced or (clear and not blind))
            if n == 3:
                # B and the clear test do not depend on the nominal; the velocity does.
                nominal = np.array([0.0, 0.0, -m.descent_speed if down else 0.0])
                c, _ = self._clearance(s, pts, vel, nominal)
                v = c.velocity.copy()
            else:
                v = np.array([c.velocity[0], c.velocity[1], -m.descent_speed if down else 0.0])
            if not _finite(v):
                v = np.zeros(3)
            v = clamp_norm(v, m.max_speed)
            if m.geofence is not None:  # horizontal fence only: landing leaves the floor
                v, _ = geofence(st.pos, v, m.geofence, 2)
            sent = s.offboard.send(Setpoint(v, s.yaw, None), t_now)
            if math.isfinite(c.B):
                self.landing_report["min_B"] = min(self.landing_report.get("min_B", math.inf), c.B)
            self.log.tick({
                "t": t_now, "wall": time.time(), "vehicle": s.spec.system_id, "mode": "land",
                "reason": "descend" if down else ("done" if id(s) in done else "wait"),
                "px": st.pos[0], "py": st.pos[1], "pz": st.pos[2],
                "vx": st.vel[0], "vy": st.vel[1], "vz": st.vel[2],
                "Fx": c.velocity[0], "Fy": c.velocity[1], "Fz": c.velocity[2] if n == 3 else 0.0,
                "Theta": c.Theta, "B": c.B, "n_obstacles": len(pts), "state_age": age,
                "compute_ms": (time.perf_counter() - wall0) * 1e3,
                "cmd_vx": sent.velocity[0], "cmd_vy": sent.velocity[1],
                "cmd_vz": sent.velocity[2],
            })  # fmt: skip

    def safe_landing(self) -> None:
        """After the mission: fly the field until clear, then descend in offboard with the
        avoidance on, down to ``landing.handover_height`` (``land`` does the rest)."""
        m = self.m
        if self.hurry or not self.sessions:
            return
        if any(s.pilot or not s.tel.armed or not self._in_control_mode(s) for s in self.sessions):
            return  # the vehicle left our mode (LAND, RTL, a pilot): as before
        clock = self.clock
        period = 1.0 / self.o.rate
        t_end = clock.now()
        rep = self.landing_report
        rep.update(method="safe", forced=False)
        self.landing_phase = "clear"
        self.say(
            "mission over: following the field until clear of obstacles (B >= B_in0 and "
            f"not approaching), at most {m.clear_timeout:g} s"
        )
        forced = False
        done: set = set()
        t_descent = t_end
        next_t = clock.now()
        last_wall = time.monotonic()
        while True:
            if self.hurry:
                self.say("landing at once (second signal)")
                break
            left = [s for s in self.sessions if not self._in_control_mode(s)]
            if left:
                self.say(f"{left[0].name} left offboard control ({left[0].tel.mode}): landing")
                break
            if any(s.tel.last_heartbeat_wall is not None
                   and time.monotonic() - s.tel.last_heartbeat_wall > m.lost_after
                   for s in self.sessions):  # fmt: skip
                self.say("link lost during the safe landing: landing")
                break
            while clock.now() < next_t and time.monotonic() - last_wall < period:
                remaining = clock.wall_for(next_t - clock.now())
                self.spin(min(remaining, 0.002) if remaining > 0.0005 else 0.0)
            self.spin(0.0)
            now = clock.now()
            if self.landing_phase == "clear":
                self.tick()
                pts, vel, blind = self._obstacles_now(now)
                checks = [self._clearance(s, pts, vel) for s in self.sessions]
                if not blind and all(ok for _, ok in checks):
                    rep["clear_wait_s"] = now - t_end
                    b = min(c.B for c, _ in checks)
                    self.say(
                        f"clear after {now - t_end:.2f} s (B {b:.3g}): descending at "
                        f"{m.descent_speed:g} m/s with the avoidance on"
                    )
                    self.landing_phase, t_descent = "descend", now
                    if self.hold.reason is not None:
                        self._end_hold()
                elif now - t_end > m.clear_timeout:
                    c = min((c for c, _ in checks), key=lambda c: c.B)
                    rep["clear_wait_s"] = now - t_end
                    rep["forced"] = forced = True
                    self.say(
                        f"WARNING: not clear after {m.clear_timeout:g} s (B {c.B:.3g}, "
                        f"dD/dt {c.dD_dt:.3g}"
                        + (", obstacle data stale" if blind else "")
                        + "): descending anyway, the avoidance stays on"
                    )
                    self.landing_phase, t_descent = "descend", now
                    if self.hold.reason is not None:
                        self._end_hold()
            else:
                self._descent_tick(forced, done)
                if len(done) == len(self.sessions):
                    rep["descent_s"] = now - t_descent
                    self.say(f"at {m.handover_height:g} m after {now - t_descent:.2f} s of descent")
                    break
                cap = 3.0 * (m.takeoff_altitude + m.altitude) / m.descent_speed + 10.0
                if now - t_descent > cap:
                    self.say(f"descent not done after {cap:.0f} s: landing")
                    break
            last_wall = time.monotonic()
            next_t += period
            if clock.now() - next_t > period:
                next_t = clock.now()
        if self.hold.reason is not None:
            self._end_hold()
        self.landing_phase = None

    def land(self, timeout: float = 60.0) -> int:
        """Land every airborne vehicle together and wait for the disarms; returns an exit code.

        Every vehicle keeps receiving hold setpoints until it is disarmed (one waiting
        for its land command would otherwise fail-safe out of OFFBOARD, and a lockstep
        simulator would stop its clock). A vehicle that sits armed on the ground
        (landed state, or < 0.15 m above where it took off and not moving) for 5 s is
        disarmed by us.
        """
        code = EXIT_OK
        todo = [
            s
            for s in self.sessions
            if s.tel is not None and (s.airborne or s.tel.armed) and not s.pilot
        ]
        for s in todo:
            s.streaming = True
        for s in todo:
            try:
                mode = s.tel.mode
                if "LAND" in mode:
                    self.say(f"{s.name}: already landing ({mode})")
                else:
                    self.say(f"{s.name}: landing")
                    s.action.land()
            except (VehicleRefused, LinkError) as exc:
                self.say(f"{s.name}: land command not confirmed: {exc}")
                code = EXIT_LANDING
            # The hold stream goes on until the disarm: LAND modes ignore it, and a
            # lockstep simulator needs it to keep its clock (and the descent) going.
        still = {id(s): s for s in todo}
        on_ground: dict[int, float] = {}
        t_start = self.clock.now() if self.sessions and self.sessions[0].tel else 0.0
        wall_cap = time.monotonic() + 3 * timeout
        while still:
            self.spin(0.01)
            now = self.clock.now()
            for key, s in list(still.items()):
                tel = s.tel
                if not tel.armed:
                    self.say(f"{s.name}: landed and disarmed")
                    s.airborne = False
                    s.streaming = False
                    del still[key]
                    continue
                st = tel.state
                resting = st is not None and (
                    tel.landed
                    or (st.pos[2] - s.ground_z < 0.15 and float(np.linalg.norm(st.vel)) < 0.1)
                )
                if not resting:
                    on_ground.pop(key, None)
                elif now - on_ground.setdefault(key, now) > 5.0:
                    self.say(f"{s.name}: on the ground but still armed after 5 s: disarming")
                    on_ground[key] = now
                    try:
                        s.action.disarm()
                    except VehicleRefused as exc:
                        self.say(f"{s.name}: {exc}")
            if still and (now - t_start > timeout or time.monotonic() > wall_cap):
                for s in still.values():
                    self.say(f"{s.name}: landing not confirmed within {timeout:.0f} s")
                    s.streaming = False
                code = EXIT_LANDING
                break
        return code

    # ---- the whole run --------------------------------------------------------------
    def run(self) -> int:
        old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        for sig in old:
            signal.signal(sig, self._signal)
        code = EXIT_OK
        wall0 = time.monotonic()
        try:
            try:
                self.connect()
                self._interruptible = True
                for s in self.sessions:
                    self.prepare(s)
                self._interruptible = False
                self.follow()
                if self.m.landing_method == "safe":
                    self.safe_landing()
            except Interrupted as exc:
                self._interruptible = False
                self.outcome = f"interrupted ({exc}) before following"
            except VehicleRefused as exc:
                self._interruptible = False
                self.say(f"REFUSED: {exc}")
                self.outcome = f"refused: {exc}"
                code = EXIT_REFUSED
            except LinkError as exc:
                self._interruptible = False
                self.say(f"LINK: {exc}")
                self.outcome = f"link: {exc}"
                code = EXIT_LINK
            land_code = self.land()
            if code == EXIT_OK:
                code = land_code
        except Exception as exc:  # noqa: BLE001 - a last resort that still lands and logs
            self.say(f"internal error: {type(exc).__name__}: {exc}")
            self.outcome = f"internal error: {exc}"
            code = EXIT_ERROR
            try:
                self.land()
            except Exception as exc2:  # noqa: BLE001
                self.say(f"landing after the internal error failed: {exc2}")
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
            self._write_summary(code, time.monotonic() - wall0)
            for s in self.sessions:
                s.link.close()
            self.log.close()
        return code

    def summary(self, code: int, wall_s: float) -> dict:
        c = np.array(self.compute_ms) if self.compute_ms else np.zeros(1)
        follow_s = (self.follow_t1 or 0.0) - (self.follow_t0 or 0.0)
        follow_wall = (self.follow_wall1 or 0.0) - (self.follow_wall0 or 0.0)
        tail = [e for t, e in self.path_errors if self.follow_t1 and t >= self.follow_t1 - 10.0]
        vehicles = []
        for s in self.sessions:
            vehicles.append({
                "system_id": s.spec.system_id,
                "connect": s.link.connect,
                "flavour": s.ident.flavour if s.ident else None,
                "setpoints_sent": s.offboard.sent if s.offboard else 0,
                "setpoints_rejected": s.offboard.rejected if s.offboard else 0,
                "link_messages": s.link.received,
                "link_bad": s.link.bad,
                "statustext": [t for _, t in s.tel.statustext] if s.tel else [],
            })  # fmt: skip
        return {
            "mission": self.m.name,
            "mission_file": _absolute(self.m.file),
            "method": self.m.method,
            "outcome": self.outcome,
            "exit_code": code,
            "rate_hz": self.o.rate,
            "ticks": self.ticks,
            "missed_ticks": self.missed,
            "follow_vehicle_s": follow_s,
            "follow_wall_s": follow_wall,
            "real_time_factor": follow_s / follow_wall if follow_wall > 0 else None,
            # CPU seconds of this process per wall second while following: near 1 means
            # the commander itself is the bottleneck, far below 1 that it was not scheduled.
            "follow_cpu_share": (
                (self.follow_cpu1 - self.follow_cpu0) / follow_wall
                if follow_wall > 0 and hasattr(self, "follow_cpu1")
                else None
            ),
            # Ticks of the mission itself (``ticks`` also counts the safe landing's).
            "achieved_rate_hz": getattr(self, "follow_ticks", self.ticks) / follow_s
            if follow_s > 0
            else None,
            "laps": self.laps,
            "holds": self.hold.count,
            "hold_s": self.hold.total_s,
            "holds_by_kind": {k: v for k, v in self.hold.by_kind.items() if not k.startswith("_")},
            "field_errors": self.field_errors,
            "min_B": self.min_B,
            "min_smooth_distance": math.sqrt(2 * self.min_Dh)
            if math.isfinite(self.min_Dh)
            else None,
            "path_error_last10s_mean": float(np.mean(tail)) if tail else None,
            "compute_ms_median": float(np.median(c)),
            "compute_ms_p99": float(np.percentile(c, 99)),
            "obstacles": self.obstacles.stats(),
            "landing": self.landing_report or {"method": self.m.landing_method},
            "vehicles": vehicles,
            "wall_s": wall_s,
        }

    def _write_summary(self, code: int, wall_s: float) -> None:
        data = self.summary(code, wall_s)
        self.log.summary(data)
        self.say(
            f"done: {data['outcome']}; exit {code}; {data['ticks']} ticks, "
            f"{data['missed_ticks']} missed, "
            f"{data['holds']} holds ({data['hold_s']:.2f} s), laps {data['laps']:.2f}, "
            f"min B {data['min_B']:.4g}, compute median {data['compute_ms_median']:.2f} ms "
            f"p99 {data['compute_ms_p99']:.2f} ms"
        )
