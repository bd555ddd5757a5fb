"""Prepare: ready, armed, airborne at the takeoff altitude, in our control mode; and regain it.

The two flows differ (bridge/action.py): PX4 wants setpoints streaming > 1 s before
OFFBOARD and takes off in AUTO.TAKEOFF; ArduPilot switches to GUIDED first and gets
no velocity setpoints until the climb is done.
"""

from __future__ import annotations

from bridge.action import VehicleRefused
from bridge.connection import PX4
from bridge.flavours import flavour
from bridge.runtime import Runtime
from bridge.session import VehicleSession

PROOF_OF_LIFE_S = 1.2  # vehicle s of setpoints before PX4 accepts OFFBOARD (it wants > 1 s)
MAX_REENTRIES = 3


def _stream_for_proof_of_life(s: VehicleSession) -> None:
    t0 = s.tel.clock.now()
    s.action.wait_until("setpoint stream", lambda: s.tel.clock.now() - t0 > PROOF_OF_LIFE_S, 5.0)


def prepare(rt: Runtime, s: VehicleSession) -> None:
    """Ready, armed, airborne at the takeoff altitude, in the offboard/guided mode."""
    a, tel = s.action, s.tel
    px4 = s.ident.flavour == PX4
    if px4:
        # Zero-velocity setpoints from the start: harmless before OFFBOARD, the proof of
        # life PX4 wants, and what keeps a lockstep simulator's clock (and pre-arm) going.
        s.streaming = True
    rt.say(f"{s.name}: waiting for a position and pre-arm checks")
    a.wait_ready(rt.m.ready_timeout)
    s.ground_z = float(tel.state.pos[2])
    s.yaw = tel.yaw if tel.yaw is not None else 0.0
    alt = rt.m.takeoff_altitude
    flying = tel.armed and not tel.landed and (tel.relative_alt or 0.0) > 0.3
    if flying:
        # Taken over in the air (e.g. after a restart of the commander): no arm, no takeoff.
        s.ground_z -= float(tel.relative_alt)
        s.airborne = True
        rt.say(f"{s.name}: already armed and flying at {tel.relative_alt:.2f} m")
    ours = flavour(s.ident.flavour).CONTROL_MODE
    if px4:
        rt.say(f"{s.name}: streaming setpoints (offboard proof of life) for > 1 s")
        _stream_for_proof_of_life(s)
    else:
        rt.say(f"{s.name}: switching to {ours}")
        a.enter_control_mode()
    if not flying:
        rt.say(f"{s.name}: arming")
        a.arm()
        s.airborne = True
        rt.say(f"{s.name}: taking off to {alt:.2f} m")
        a.takeoff(alt, s.ground_z)
    if px4:
        rt.say(f"{s.name}: switching to {ours}")
        a.enter_control_mode()
    s.streaming = True
    if tel.yaw is not None:
        s.yaw = tel.yaw


def regain(rt: Runtime, s: VehicleSession) -> tuple[bool, str]:
    """The vehicle left OFFBOARD/GUIDED during the mission: re-engage, or say why not.

    PX4's offboard-loss failsafe parks the vehicle in AUTO.LOITER (and lands it a
    few seconds later): once the link is back we stream setpoints for > 1 s and
    switch to OFFBOARD again (3 times at most). A manual mode means a pilot took
    over: the mission ends and the vehicle is left to the pilot. Anything else
    (LAND, RTL, ...) ends the mission and the landing phase follows.
    Returns (back in control, the outcome if not).
    """
    fl = flavour(s.ident.flavour)
    mode, ours = s.tel.mode, fl.CONTROL_MODE
    if fl.is_manual(mode):
        s.pilot = True
        rt.say(f"{s.name} switched to {mode}: a pilot has it, ending the mission")
        return False, f"pilot took over ({s.name} in {mode})"
    if mode == fl.FAILSAFE_HOLD and s.tel.armed and s.reentries < MAX_REENTRIES:
        s.reentries += 1
        rt.say(f"{s.name} is in {mode} (failsafe hold): re-entering {ours} "
               f"({s.reentries}/{MAX_REENTRIES})")  # fmt: skip
        for v in rt.sessions:
            v.streaming = True
        try:
            _stream_for_proof_of_life(s)
            s.action.enter_control_mode()
            rt.say(f"{s.name}: back in {ours}")
            return True, ""
        except VehicleRefused as exc:
            rt.say(f"{s.name}: could not re-enter {ours}: {exc}")
        finally:
            for v in rt.sessions:
                v.streaming = False
    rt.say(f"{s.name} left {ours} (now {mode}): ending the mission")
    return False, f"vehicle left control ({s.name} in {mode})"
