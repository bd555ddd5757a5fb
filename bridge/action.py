"""Action plugin: arm, take off, mode changes, land; timeouts, retries, clear refusals.

Commands go out as COMMAND_LONG and are answered by COMMAND_ACK with the same
command id. ``MAV_RESULT_TEMPORARILY_REJECTED`` and a missing ack are retried
(the confirmation field counts the retransmissions, as MAVLink asks);
``IN_PROGRESS`` extends the wait; ``DENIED``, ``FAILED`` and ``UNSUPPORTED`` end
the attempt with :class:`VehicleRefused`, whose message names the step, the
result and the vehicle's own latest STATUSTEXT (usually its reason).

The two flows (PX4 and ArduPilot differ):

- PX4: setpoints already streaming for more than 1 s (offboard proof of life),
  arm, ``MAV_CMD_NAV_TAKEOFF`` (AUTO.TAKEOFF; param 7 is AMSL, so home + altitude),
  then ``DO_SET_MODE`` OFFBOARD (main mode 6). Land: ``MAV_CMD_NAV_LAND``
  (AUTO.LAND), then wait for the auto-disarm.
- ArduPilot Copter: ``DO_SET_MODE`` GUIDED (4), arm, ``MAV_CMD_NAV_TAKEOFF``
  (param 7 relative to home), and no velocity setpoints until the climb is
  done (a GUIDED velocity target would end the takeoff). Land: mode LAND (9).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from bridge.connection import PX4, Link, mavlink
from bridge.flavours import flavour
from bridge.telemetry import Telemetry


class VehicleRefused(RuntimeError):
    """The vehicle refused a step, or did not do it in time; the message says which and why."""


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


# HEARTBEAT (1 Hz) is the only message that carries the mode and the armed flag, so a
# wait for it of N vehicle seconds is N chances: at 20 % loss three in a row are lost
# 0.8 % of the time (a 3 s wait failed an acked OFFBOARD so), eight in a row 3e-6.
HEARTBEAT_WAIT_S = 8.0

Spin = Callable[[float], None]  # wait up to dt wall seconds, pumping links and keepalives
Say = Callable[[str], None]


class Action:
    """Commands for one vehicle. ``spin`` keeps every link alive while we wait."""

    def __init__(
        self,
        link: Link,
        telemetry: Telemetry,
        spin: Spin,
        say: Say = print,
        *,
        ack_timeout: float = 1.0,
        # 10 tries: 20 % loss each way fails a round trip 36 % of the time, all ten 4e-5
        # (seven, 8e-4 a command: a few a flight)
        retries: int = 9,
    ) -> None:
        self.link = link
        self.tel = telemetry
        self.spin = spin
        self.say = say
        self.ack_timeout = ack_timeout
        self.retries = retries
        self._acks: list[object] = []
        link.on("COMMAND_ACK", self._ack)

    def _ack(self, msg: object) -> None:
        if msg.get_srcSystem() == self.tel.system_id:
            self._acks.append(msg)

    # ---- generic ------------------------------------------------------------------
    def command(self, what: str, command: int, *params: float, retries: int | None = None) -> int:
        """COMMAND_LONG with ack, retries; returns MAV_RESULT_ACCEPTED or raises VehicleRefused."""
        p = list(params) + [0.0] * (7 - len(params))
        retries = self.retries if retries is None else retries
        last_result: int | None = None
        for attempt in range(retries + 1):
            self._acks.clear()
            self.link.mav.command_long_send(
                self.tel.system_id, 1, command, min(attempt, 255), *p[:7]
            )
            deadline = time.monotonic() + self.ack_timeout
            while time.monotonic() < deadline:
                self.spin(0.01)
                ack = next((a for a in self._acks if a.command == command), None)
                if ack is None:
                    continue
                self._acks.remove(ack)
                last_result = int(ack.result)
                if last_result == mavlink.MAV_RESULT_ACCEPTED:
                    return last_result
                if last_result == mavlink.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + self.ack_timeout
                    continue
                if last_result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                    break  # retry after a pause
                raise VehicleRefused(self._refusal(what, command, last_result))
            if attempt < retries:
                self.pause(0.3)
        if last_result is None:
            raise VehicleRefused(
                f"{what}: no COMMAND_ACK for {command_name(command)} after {retries + 1} tries "
                f"({self.ack_timeout:.1f} s each)"
            )
        raise VehicleRefused(self._refusal(what, command, last_result))

    def pause(self, dt: float) -> None:
        """Keep every link alive for ``dt`` wall seconds (spin returns early on traffic)."""
        end = time.monotonic() + dt
        while time.monotonic() < end:
            self.spin(min(0.01, max(end - time.monotonic(), 0.0)))

    def _refusal(self, what: str, command: int, result: int) -> str:
        text = self.tel.last_refusal_text()
        why = f"; vehicle says: {text!r}" if text else ""
        return f"{what}: vehicle refused {command_name(command)} ({result_name(result)}){why}"

    def wait_until(
        self, what: str, predicate: Callable[[], bool], timeout: float, *, vehicle_time: bool = True
    ) -> None:
        """Spin until ``predicate()``; ``timeout`` in vehicle seconds (or wall seconds).

        Vehicle seconds are those its own stamps say have passed (``clock.t_last``), not
        the clock's extrapolation: a strict lockstep world stands still while it waits
        for a setpoint, and at 13x a 250 ms wait extrapolated to 3.3 s. A vehicle silent
        for ``timeout`` wall seconds has not done it either (nor will it say so)."""
        clock = self.tel.clock
        use_vehicle = vehicle_time and clock.valid
        start = clock.t_last if use_vehicle else time.monotonic()
        wall_cap = time.monotonic() + max(timeout * 3.0, timeout + 10.0)
        while not predicate():
            wall = time.monotonic()
            if use_vehicle:
                late = clock.t_last - start > timeout or wall - clock.wall_last > timeout
            else:
                late = wall - start > timeout
            if late or wall > wall_cap:
                text = self.tel.last_refusal_text()
                why = f"; vehicle says: {text!r}" if text else ""
                raise VehicleRefused(f"{what}: not done within {timeout:.1f} s{why}")
            self.spin(0.01)

    # ---- steps --------------------------------------------------------------------
    def wait_ready(self, timeout: float = 15.0) -> None:
        """Wait for a local position and for the pre-arm check bit (when the vehicle reports it)."""
        self.wait_until(
            "waiting for a local position (LOCAL_POSITION_NED)",
            lambda: self.tel.state is not None,
            timeout,
            vehicle_time=False,
        )
        t0 = time.monotonic()

        def ready() -> bool:
            # A vehicle that never reports the pre-arm bit (or no SYS_STATUS at all) is asked.
            if self.tel.prearm_ok is None:
                return time.monotonic() - t0 > 3.0
            return self.tel.prearm_ok

        try:
            self.wait_until(
                "waiting for pre-arm checks (SYS_STATUS)",
                ready,
                timeout,
                vehicle_time=False,
            )
        except VehicleRefused as exc:
            # The vehicle has the last word: ask it, and report its answer (and reason).
            self.say(f"pre-arm checks still failing ({exc}); asking the vehicle to arm anyway")

    def arm(self, timeout: float = HEARTBEAT_WAIT_S) -> None:
        self.command("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        self.wait_until("arm (HEARTBEAT armed flag)", lambda: self.tel.armed, timeout)

    def disarm(self, force: bool = False) -> None:
        self.command("disarm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0 if force else 0.0)

    def set_mode(self, mode: int, sub: int = 0, timeout: float = HEARTBEAT_WAIT_S) -> None:
        """DO_SET_MODE with the custom mode (PX4: main, sub; ArduPilot: the mode number)."""
        fl = flavour(self.tel.flavour)
        what = f"switch to {fl.NAME} mode {fl.mode_name(fl.custom_mode(mode, sub))}"
        params = (float(mode), float(sub)) if sub else (float(mode),)
        self.command(
            what,
            mavlink.MAV_CMD_DO_SET_MODE,
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            *params,
        )
        self.wait_until(
            what + " (HEARTBEAT custom_mode)",
            lambda: fl.is_mode(self.tel.custom_mode, mode, sub),
            timeout,
        )

    def enter_control_mode(self) -> None:
        """OFFBOARD (PX4) or GUIDED (ArduPilot): the mode our setpoints fly in."""
        self.set_mode(*flavour(self.tel.flavour).control_mode_params())

    def takeoff(self, altitude: float, ground_z: float, timeout: float = 30.0) -> None:
        """Climb ``altitude`` metres above ``ground_z`` (world z); waits for 90 % of it."""
        if self.tel.flavour == PX4:
            home = self.tel.home_altitude_amsl
            # PX4 reads param 7 as AMSL; NaN means its own MIS_TAKEOFF_ALT.
            alt7 = home + altitude if home is not None else math.nan
        else:
            alt7 = altitude  # ArduPilot: metres above home
        self.command(
            f"take off to {altitude:.2f} m",
            mavlink.MAV_CMD_NAV_TAKEOFF,
            0.0,
            0.0,
            0.0,
            math.nan,
            math.nan,
            math.nan,
            alt7,
        )
        target = ground_z + 0.9 * altitude
        self.wait_until(
            f"climb to {altitude:.2f} m",
            lambda: self.tel.state is not None and self.tel.state.pos[2] >= target,
            timeout,
        )

    def land(self) -> None:
        fl = flavour(self.tel.flavour)
        if self.tel.flavour != PX4:
            self.set_mode(*fl.land_mode_params())
            return
        try:
            self.command(
                "land",
                mavlink.MAV_CMD_NAV_LAND,
                0.0,
                0.0,
                0.0,
                math.nan,
                math.nan,
                math.nan,
                math.nan,
            )
        except VehicleRefused as exc:
            self.say(f"{exc}; trying DO_SET_MODE AUTO.LAND")
            self.set_mode(*fl.land_mode_params())

    def wait_disarmed(self, timeout: float = 60.0) -> None:
        """Wait for touchdown and auto-disarm; disarm if the vehicle sits armed on the ground."""
        landed_since: list[float] = []

        def done() -> bool:
            if not self.tel.armed:
                return True
            if self.tel.landed:
                now = self.tel.clock.now()
                if not landed_since:
                    landed_since.append(now)
                elif now - landed_since[0] > 5.0:
                    self.say("landed but still armed after 5 s: disarming")
                    landed_since[0] = now
                    try:
                        self.disarm()
                    except VehicleRefused as exc:
                        self.say(str(exc))
            return False

        self.wait_until("land and disarm", done, timeout)
