"""The commander process: the phases of ``bridge/phases/`` in order, on one runtime.

connect -> prepare (each vehicle) -> follow -> safe landing (by default) -> land. The
per-tick computation (:class:`bridge.controller.FieldController`, the joint field of
several vehicles) is ``bridge/controller.py``'s; this module only sequences the
phases, maps their failures to the documented exit codes and writes the summary.

Exit codes (bridge/session.py): 0 done and landed, 1 internal error, 2 bad command
line or mission file, 3 no vehicle / link lost, 4 the vehicle refused a step,
5 landing not confirmed.
"""

from __future__ import annotations

import signal
import time

from bridge.action import VehicleRefused
from bridge.clock import VehicleClock
from bridge.connection import LinkError
from bridge.controller import FieldController, JointFieldController
from bridge.envelope import envelope_lines, mission_envelope
from bridge.holds import HoldTracker
from bridge.logs import RunLog
from bridge.mission import ANONYMOUS_SOURCES, DEFAULT_RESPONSE, Mission
from bridge.obstacles import (
    RANGEFINDER_TRACKER,
    CloudObstacles,
    MavlinkObstacles,
    NoObstacles,
    StaticObstacles,
)
from bridge.phases.connect import connect
from bridge.phases.follow import Follow
from bridge.phases.landing import SafeLanding, land_all
from bridge.phases.prepare import prepare, regain
from bridge.runtime import Runtime
from bridge.session import (
    EXIT_ERROR,
    EXIT_LINK,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
    Interrupted,
    ObstacleSource,
    Options,
    VehicleSession,
)
from bridge.summary import RunSummary, build_summary

__all__ = ["EXIT_USAGE", "Commander", "Options", "make_obstacles"]


class Commander:
    """Runs one mission; :meth:`run` returns the process exit code.

    connect -> prepare (each vehicle) -> follow -> safe landing -> land, on one
    :class:`bridge.runtime.Runtime`; the phases live in ``bridge/phases/``.
    """

    def __init__(self, mission: Mission, opts: Options) -> None:
        self.m = mission
        self.o = opts
        self.log = RunLog(opts.log_dir, echo=not opts.quiet)
        self.rt = Runtime(mission, opts, self.log)
        self.obstacles = make_obstacles(mission)
        if len(mission.vehicles) > 1:
            self.joint: JointFieldController | None = JointFieldController(mission, rate=opts.rate)
            self.controllers: list[FieldController] = []
        else:
            self.joint = None
            spec = mission.vehicles[0]
            self.controllers = [
                FieldController(mission, curve=spec.curve, reverse=spec.reverse, rate=opts.rate)
            ]
        self.following = Follow(self.rt, self.obstacles, self.controllers, self.joint)
        self.landing = SafeLanding(self.rt, self.obstacles, self.following)
        self.outcome = "not started"
        self.envelope = mission_envelope(mission)

    # The parts a test (or a caller) drives one at a time.
    @property
    def sessions(self) -> list[VehicleSession]:
        return self.rt.sessions

    @property
    def clock(self) -> VehicleClock:
        return self.rt.clock

    @property
    def hold(self) -> HoldTracker:
        return self.rt.holds

    @property
    def field_errors(self) -> int:
        return self.following.stats.field_errors

    @property
    def follow_t0(self) -> float | None:
        return self.following.stats.t0

    @follow_t0.setter
    def follow_t0(self, t: float) -> None:
        self.following.stats.t0 = t

    def say(self, text: str) -> None:
        self.rt.say(text)

    def spin(self, dt: float) -> None:
        self.rt.spin(dt)

    def connect(self) -> None:
        connect(self.rt, self.obstacles)

    def tick(self) -> None:
        self.following.tick()

    # ---- the whole run --------------------------------------------------------------
    def _fly(self) -> int:
        """The phases up to the hand-over; an exit code (EXIT_OK if nothing went wrong)."""
        rt = self.rt
        # Said before anything flies: what the vehicle can keep, and why not if it cannot.
        for line in envelope_lines(self.m, self.envelope):
            self.say(f"envelope: {line}")
        try:
            self.connect()
            rt.interruptible = True
            for s in rt.sessions:
                prepare(rt, s)
            rt.interruptible = False
            try:
                self.following.run(lambda s: regain(rt, s))
            finally:
                self.outcome = self.following.outcome
            if self.m.landing_method == "safe":
                self.landing.run()
        except Interrupted as exc:
            self.outcome = f"interrupted ({exc}) before following"
        except VehicleRefused as exc:
            self.say(f"REFUSED: {exc}")
            self.outcome = f"refused: {exc}"
            return EXIT_REFUSED
        except LinkError as exc:
            self.say(f"LINK: {exc}")
            self.outcome = f"link: {exc}"
            return EXIT_LINK
        finally:
            rt.interruptible = False
        return EXIT_OK

    def run(self) -> int:
        rt = self.rt
        old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        for sig in old:
            signal.signal(sig, rt.on_signal)
        code = EXIT_OK
        wall0 = time.monotonic()
        try:
            code = self._fly()
            land_code = land_all(rt)
            if code == EXIT_OK:
                code = land_code
        except Exception as exc:  # noqa: BLE001 - a last resort that still lands and logs
            self.say(f"internal error: {type(exc).__name__}: {exc}")
            self.outcome = f"internal error: {exc}"
            code = EXIT_ERROR
            try:
                land_all(rt)
            except Exception as exc2:  # noqa: BLE001
                self.say(f"landing after the internal error failed: {exc2}")
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
            self._write_summary(code, time.monotonic() - wall0)
            for s in rt.sessions:
                s.link.close()
            self.log.close()
            if rt.timeline is not None:
                rt.timeline.write()
        return code

    def summary(self, code: int, wall_s: float) -> RunSummary:
        return build_summary(
            self.m,
            self.o,
            outcome=self.outcome,
            code=code,
            wall_s=wall_s,
            stats=self.following.stats,
            holds=self.rt.holds,
            obstacles=self.obstacles.stats(),
            landing=self.landing.report or {"method": self.m.landing_method},
            sessions=self.rt.sessions,
            envelope={
                "inside": self.envelope.inside,
                "reasons": list(self.envelope.reasons),
                "warnings": list(self.envelope.warnings),
            },
            still_ticks=self.rt.still_ticks,
            busy_poll={
                "mode": self.rt.busy.mode,
                "enabled": self.rt.busy.enabled,
                **self.rt.busy.stats.as_dict(),
            },  # fmt: skip
        )

    def _write_summary(self, code: int, wall_s: float) -> None:
        data = self.summary(code, wall_s)
        self.log.summary(data)
        self.say(
            f"done: {data.outcome}; exit {code}; {data.ticks} ticks, "
            f"{data.missed_ticks} missed, "
            f"{data.holds} holds ({data.hold_s:.2f} s), laps {data.laps:.2f}, "
            f"min B {data.min_B:.4g}, compute median {data.compute_ms_median:.2f} ms "
            f"p99 {data.compute_ms_p99:.2f} ms"
            + (f", {data.saturated.ticks} clamped ticks" if data.saturated.ticks else "")
        )


def make_obstacles(m: Mission) -> ObstacleSource:
    """The mission's obstacle source: none, a static list, or the MAVLink tracker."""
    if m.obstacle_source == "none":
        return NoObstacles(m.dimension)
    if m.obstacle_source == "static":
        return StaticObstacles(m.static_obstacles, m.dimension)
    # No track may be faster than the vehicle: such an obstacle is outside the envelope
    # whatever the margin, and such speeds were wrong data (cloud associations over
    # MAVLink at 13-27 m/s; one outlier on a young point track, 14.7 m/s) whose margin
    # (L4) of metres displaced every other point and switched the avoidance off.
    speed_limit = (m.response if m.response is not None else DEFAULT_RESPONSE).speed_max
    if m.obstacle_source in ANONYMOUS_SOURCES:
        # anonymous range returns: no scenario obstacle is known in advance
        tracker = dict(m.tracker)
        if m.obstacle_source == "rangefinders":
            # a ring of single beams hits an object once or twice a reading: every
            # return may be an object (the mission's own keys still win)
            tracker = {**RANGEFINDER_TRACKER, **tracker}
        tracker.setdefault("max_speed", speed_limit)
        return CloudObstacles(
            m.dimension,
            system_id=m.obstacle_system_id,
            tracker=tracker,
            keep_tracks=3.0 * m.hold_after,
        )
    if not m.scenario.obstacles:
        # Nothing to observe: do not wait for data that will never come.
        return NoObstacles(m.dimension)
    return MavlinkObstacles(
        m.dimension,
        m.scenario.obstacles,
        system_id=m.obstacle_system_id,
        tracker={"max_speed": speed_limit, **m.tracker},
        keep_tracks=3.0 * m.hold_after,
        use=m.obstacle_use,
        max_rate=m.obstacle_max_rate,
    )
