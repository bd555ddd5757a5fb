"""The way down: the safe landing (fly the field until clear, descend with the avoidance on),
then the hand-over to the autopilot's LAND and the wait for the disarms.

The safe landing (bridge/mission.py, "Landing"): after the mission the vehicle keeps
flying the safe field until it is clear (B >= B_in0 and not approaching within the
descent's horizon, or ``clear_timeout``), then descends in offboard with the landing
field (the safe field with "go down" as nominal, :func:`bridge.controller.landing_field`)
down to ``handover_height``; :func:`land_all` does the rest.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bridge.action import VehicleRefused
from bridge.connection import LinkError
from bridge.controller import Clearance, landing_field
from bridge.logs import TickRow, command_fields, state_fields
from bridge.offboard import Setpoint
from bridge.phases.follow import Follow
from bridge.runtime import Runtime
from bridge.session import EXIT_LANDING, EXIT_LINK, EXIT_OK, ObstacleSource, VehicleSession
from flightvf.outer_loop import clamp_norm, geofence
from flightvf.vehicle_model import inflated_params


def _finite(v: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(v)))


class SafeLanding:
    """Clear, then descend; :meth:`run` returns when every vehicle is at the hand-over height."""

    def __init__(self, rt: Runtime, obstacles: ObstacleSource, follow: Follow) -> None:
        self.rt = rt
        self.obstacles = obstacles
        self.follow = follow  # its tick flies the mission's field while we wait to be clear
        self.phase: str | None = None  # "clear" | "descend"
        self.report: dict = {}

    def clearance(
        self,
        s: VehicleSession,
        pts: np.ndarray,
        vel: np.ndarray,
        nominal: np.ndarray | None = None,
    ) -> tuple[Clearance, bool]:
        """The landing field at the vehicle and whether it is clear to go down."""
        m = self.rt.m
        n = m.dimension
        pos = s.tel.state.pos
        nom = np.zeros(n) if nominal is None else nominal
        params = self.landing_params(pos[:n], pts, vel, s.tel.state.vel[:n])
        c = landing_field(pos[:n], pts, vel, params, nom)
        height = float(pos[2]) - s.ground_z
        T = max(height - m.handover_height, 0.0) / m.descent_speed + m.landing_horizon
        b0 = params.B_in0
        clear = c.B >= b0 and c.B + T * min(c.dD_dt, 0.0) >= b0
        return c, clear

    def landing_params(self, p: np.ndarray, pts: np.ndarray, vel: np.ndarray, v: np.ndarray):
        """The field's parameters for the way down: λ + δ with the vehicle margin of the
        mission's outer loop (flightvf.vehicle_model), the same as while following."""
        m = self.rt.m
        ctl = self.follow.controllers[0] if self.follow.controllers else None
        policy = ctl.config.margin if ctl is not None else None
        if policy is None or policy.mode == "none" or len(pts) == 0:
            return m.params
        # One λ + δ for every point (not each its own, (L4)): on the way down the vehicle
        # keeps the largest margin from all of them.
        mg = ctl.margin(p, pts, vel, v)
        return inflated_params(m.params, mg.delta, mg.width)

    def obstacles_now(self, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        pts, vel, age = self.obstacles.estimate(t)
        if not self.rt.m.obstacle_feedforward:  # the ablation, as in following
            vel = np.zeros_like(vel)
        blind = self.obstacles.expected and age > self.rt.m.hold_after
        return pts, vel, blind

    def descent_tick(self, forced: bool, done: set) -> None:
        """One tick of the offboard descent with the obstacle field on, every vehicle."""
        rt, m = self.rt, self.rt.m
        n = m.dimension
        t_now = rt.now()
        stamp = rt.tick_seen or 0.0  # the state these setpoints answer (Runtime.pace)
        wall0 = time.perf_counter()
        pts, vel, blind = self.obstacles_now(t_now)
        for s in rt.sessions:
            st = s.tel.state
            age = s.tel.state_age()
            if st is None or age > m.state_timeout:
                sent = s.offboard.hold(stamp, s.yaw)
                rt.log.tick(TickRow(t=t_now, wall=time.time(), vehicle=s.spec.system_id,
                                    mode="land", reason="state", state_age=age,
                                    **command_fields(sent.velocity)))  # fmt: skip
                continue
            height = float(st.pos[2]) - s.ground_z
            if height <= m.handover_height:
                done.add(id(s))
            c, clear = self.clearance(s, pts, vel)
            down = id(s) not in done and (forced or (clear and not blind))
            if n == 3:
                # B and the clear test do not depend on the nominal; the velocity does.
                nominal = np.array([0.0, 0.0, -m.descent_speed if down else 0.0])
                c, _ = self.clearance(s, pts, vel, nominal)
                v = c.velocity.copy()
            else:
                v = np.array([c.velocity[0], c.velocity[1], -m.descent_speed if down else 0.0])
            if not _finite(v):
                v = np.zeros(3)
            v = clamp_norm(v, m.max_speed)
            if m.geofence is not None:  # horizontal fence only: landing leaves the floor
                v, _ = geofence(st.pos, v, m.geofence, 2)
            sent = s.offboard.send(Setpoint(v, s.yaw, None), stamp)
            if math.isfinite(c.D_h):
                # Theorem 1's barrier for the user's λ; c.B is for λ + δ (the margin).
                B_user = c.D_h - 0.5 * m.params.lam**2
                self.report["min_B"] = min(self.report.get("min_B", math.inf), B_user)
            rt.log.tick(TickRow(
                t=t_now, wall=time.time(), vehicle=s.spec.system_id, mode="land",
                reason="descend" if down else ("done" if id(s) in done else "wait"),
                Fx=c.velocity[0], Fy=c.velocity[1], Fz=c.velocity[2] if n == 3 else 0.0,
                Theta=c.Theta, B=c.B, n_obstacles=len(pts), state_age=age,
                compute_ms=(time.perf_counter() - wall0) * 1e3,
                **state_fields(st.pos, st.vel), **command_fields(sent.velocity),
            ))  # fmt: skip

    def _stop_early(self) -> bool:
        rt = self.rt
        if rt.hurry:
            rt.say("landing at once (second signal)")
            return True
        left = rt.left_control()
        if left is not None:
            rt.say(f"{left.name} left offboard control ({left.tel.mode}): landing")
            return True
        if rt.lost_link() is not None:
            rt.say("link lost during the safe landing: landing")
            return True
        return False

    def _clear_tick(self, now: float, t_end: float) -> bool:
        """One tick of the clear wait (the mission's field); True when the descent starts."""
        rt, m, rep = self.rt, self.rt.m, self.report
        self.follow.tick()
        pts, vel, blind = self.obstacles_now(now)
        checks = [self.clearance(s, pts, vel) for s in rt.sessions]
        if not blind and all(ok for _, ok in checks):
            rep["clear_wait_s"] = now - t_end
            b = min(c.B for c, _ in checks)
            rt.say(
                f"clear after {now - t_end:.2f} s (B {b:.3g}): descending at "
                f"{m.descent_speed:g} m/s with the avoidance on"
            )
            return True
        if now - t_end > m.clear_timeout:
            c = min((c for c, _ in checks), key=lambda c: c.B)
            rep["clear_wait_s"] = now - t_end
            rep["forced"] = True
            rt.say(
                f"WARNING: not clear after {m.clear_timeout:g} s (B {c.B:.3g}, "
                f"dD/dt {c.dD_dt:.3g}"
                + (", obstacle data stale" if blind else "")
                + "): descending anyway, the avoidance stays on"
            )
            return True
        return False

    def run(self) -> None:
        rt, m = self.rt, self.rt.m
        if rt.hurry or not rt.sessions:
            return
        if any(s.pilot or not s.tel.armed or not s.tel.in_control_mode() for s in rt.sessions):
            return  # the vehicle left our mode (LAND, RTL, a pilot): as before
        clock, period = rt.clock, rt.period
        t_end = clock.now()
        rep = self.report
        rep.update(method="safe", forced=False)
        self.phase = rt.landing = "clear"
        rt.say(
            "mission over: following the field until clear of obstacles (B >= B_in0 and "
            f"not approaching), at most {m.clear_timeout:g} s"
        )
        done: set = set()
        t_descent = t_end
        next_t = clock.now()
        last_wall = time.monotonic()
        cap = 3.0 * (m.takeoff_altitude + m.altitude) / m.descent_speed + 10.0
        while not self._stop_early():
            rt.pace(next_t, last_wall)
            now = clock.now()
            if self.phase == "clear":
                if self._clear_tick(now, t_end):
                    self.phase, t_descent = "descend", now
                    if rt.holds.current is not None:
                        rt.holds.end(now)
            else:
                self.descent_tick(rep["forced"], done)
                if len(done) == len(rt.sessions):
                    rep["descent_s"] = now - t_descent
                    rt.say(f"at {m.handover_height:g} m after {now - t_descent:.2f} s of descent")
                    break
                if now - t_descent > cap:
                    rt.say(f"descent not done after {cap:.0f} s: landing")
                    break
            last_wall = time.monotonic()
            next_t += period
            if clock.now() - next_t > period:
                next_t = clock.now()
        if rt.holds.current is not None:
            rt.holds.end(rt.now())
        self.phase = None
        rt.landing = False


def _resting(s: VehicleSession) -> bool:
    st, tel = s.tel.state, s.tel
    return st is not None and (
        tel.landed or (st.pos[2] - s.ground_z < 0.15 and float(np.linalg.norm(st.vel)) < 0.1)
    )


def land_all(rt: Runtime, timeout: float = 60.0) -> int:
    """Land every airborne vehicle together and wait for the disarms; returns an exit code.

    Every vehicle keeps receiving hold setpoints until it is disarmed (one waiting
    for its land command would otherwise fail-safe out of OFFBOARD, and a lockstep
    simulator would stop its clock). A vehicle that sits armed on the ground
    (landed state, or < 0.15 m above where it took off and not moving) for 5 s is
    disarmed by us. A vehicle not heard for ``link.lost_after`` wall seconds gets no
    command and no wait (its own failsafe lands it): EXIT_LINK, at once.
    """
    code = EXIT_OK
    todo = [
        s for s in rt.sessions if s.tel is not None and (s.airborne or s.tel.armed) and not s.pilot
    ]
    for s in [s for s in todo if rt.silent(s)]:
        rt.say(f"{s.name}: nothing heard for {rt.m.lost_after:g} s: no land command, "
               "its own failsafe has it")  # fmt: skip
        todo.remove(s)
        code = EXIT_LINK
    for s in todo:
        s.streaming = True
    for s in todo:
        try:
            mode = s.tel.mode
            if "LAND" in mode:
                rt.say(f"{s.name}: already landing ({mode})")
            else:
                rt.say(f"{s.name}: landing")
                s.action.land()
        except (VehicleRefused, LinkError) as exc:
            rt.say(f"{s.name}: land command not confirmed: {exc}")
            if code == EXIT_OK:
                code = EXIT_LANDING
        # The hold stream goes on until the disarm: LAND modes ignore it, and a
        # lockstep simulator needs it to keep its clock (and the descent) going.
    still = {id(s): s for s in todo}
    on_ground: dict[int, float] = {}
    t_start = rt.now() if rt.sessions and rt.sessions[0].tel else 0.0
    wall_cap = time.monotonic() + 3 * timeout
    while still:
        rt.spin(0.01)
        now = rt.now()
        for key, s in list(still.items()):
            if not s.tel.armed:
                rt.say(f"{s.name}: landed and disarmed")
                s.airborne = False
                s.streaming = False
                del still[key]
                continue
            if rt.silent(s):
                rt.say(f"{s.name}: went silent while landing ({rt.m.lost_after:g} s): "
                       "not waiting for it")  # fmt: skip
                s.streaming = False
                del still[key]
                code = EXIT_LINK
                continue
            if not _resting(s):
                on_ground.pop(key, None)
            elif now - on_ground.setdefault(key, now) > 5.0:
                rt.say(f"{s.name}: on the ground but still armed after 5 s: disarming")
                on_ground[key] = now
                try:
                    s.action.disarm()
                except VehicleRefused as exc:
                    rt.say(f"{s.name}: {exc}")
        if still and (now - t_start > timeout or time.monotonic() > wall_cap):
            for s in still.values():
                rt.say(f"{s.name}: landing not confirmed within {timeout:.0f} s")
                s.streaming = False
            code = EXIT_LANDING if code == EXIT_OK else code
            break
    return code
