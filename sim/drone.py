"""One quadrotor: a PyBullet body, its rotors, its inner loop and its flight modes.

Once per physics step the body's state is read (two PyBullet calls), the inner
loop and the rotors run, and the wrench is applied (two calls; Bullet clears
external forces after every step, so they are re-applied every step). With the
compiled fleet (`sim.fleet`, the default) the world does this for all vehicles
from their rows; :meth:`Vehicle._pre_step` is the readable reference in plain
floats (``World(compiled=False)``).

Flight modes (``Vehicle.mode``): ``"disarmed"``, ``"idle"`` (armed on the
ground, rotors at idle), ``"takeoff"``, ``"hold"`` / ``"position"``,
``"velocity"``, ``"land"``. Touchdown is detected from height above ground and
speed; landing ends disarmed, like PX4's auto-disarm after land.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pybullet as p

from sim import fleet
from sim.airframes import Airframe
from sim.control import InnerLoop
from sim.motors import RPM_TO_RAD, Motors
from sim.sensors import StateNoise, noisy_state
from sim.state import VehicleState, quat_to_matrix, quat_to_rpy

__all__ = ["Vehicle", "VehicleState", "LANDED_STATE"]

log = logging.getLogger(__name__)

_get_pose = p.getBasePositionAndOrientation
_get_velocity = p.getBaseVelocity
_apply_force = p.applyExternalForce
_apply_torque = p.applyExternalTorque
_WORLD_FRAME = p.WORLD_FRAME

# MAV_LANDED_STATE values (numbers only: this layer does not import MAVLink).
LANDED_STATE = {"undefined": 0, "on_ground": 1, "in_air": 2, "takeoff": 3, "landing": 4}

_TOUCHDOWN_HEIGHT = 0.03  # m above the resting height
_AIRBORNE_HEIGHT = 0.05
_TOUCHDOWN_SPEED = 0.15  # m/s
_TOUCHDOWN_TIME = 0.25  # s of rest before touchdown is declared
_TAKEOFF_DONE = 0.05  # m from the takeoff altitude
_TOUCHDOWN_THRUST = 0.85  # thrust command below this fraction of the weight
_NOISE_BLOCK = 64  # estimate samples drawn at once


def _finite(values, n: int, name: str) -> tuple | None:
    try:
        vals = tuple(float(x) for x in values)
    except (TypeError, ValueError):
        log.warning("rejected %s setpoint %r: not numbers", name, values)
        return None
    if len(vals) != n or not all(math.isfinite(x) for x in vals):
        log.warning("rejected %s setpoint %r: need %d finite numbers", name, values, n)
        return None
    return vals


class Vehicle:
    """A quadrotor in a :class:`sim.world.World` (create it through the world)."""

    def __init__(
        self,
        index: int,
        airframe: Airframe,
        body: int,
        client: int,
        dt: float,
        rest_height: float,
        rng: np.random.Generator,
        noise: StateNoise,
        drag: bool = True,
        ground_effect: bool = False,
        ground_z: float | None = 0.0,
        *,
        row: np.ndarray | None = None,
    ) -> None:
        self.index = index
        self.airframe = airframe
        self.body = body
        self.client = client
        self.dt = dt
        self.rest_height = rest_height
        self.rng = rng
        self.noise = noise
        self.drag = drag
        self.ground_effect = ground_effect
        self.ground_z = 0.0 if ground_z is None else ground_z
        self.has_ground = ground_z is not None
        self._use_ground_effect = ground_effect and self.has_ground
        self._drag_xy = -airframe.drag_xy
        self._drag_z = -airframe.drag_z
        # A vehicle resting on the ground skips the land detector until it rises.
        self._airborne_z = self.ground_z + rest_height + _AIRBORNE_HEIGHT
        # Everything the compiled step reads or writes for this vehicle (sim.fleet.ROW): by
        # default a private row, in a world a row of its (N, ROW) array.
        r = self._row = np.zeros(fleet.ROW) if row is None else row
        self.motors = Motors(airframe, dt, r[fleet.ROW_RPM : fleet.ROW_RPM + 4])
        self.control = InnerLoop(airframe, dt, r[: fleet.NX])
        r[fleet.ROW_TAIL + 2] = self.ground_z if self._use_ground_effect else math.nan
        self._wind = (0.0, 0.0, 0.0)
        self._mode = "disarmed"
        self._landed = True
        self.t = 0.0
        self._rest_time = 0.0
        self._low_thrust = _TOUCHDOWN_THRUST * airframe.weight
        self._takeoff_alt = 0.0
        self._estimate: VehicleState | None = None
        self._est_raw: tuple | None = None
        self._est_period = max(1, round(1.0 / (noise.rate * dt)))
        self._steps = 0
        self._noise = np.empty((0, 12))
        self._noise_next = 0
        # Above this height the land detector has nothing to do (see _refresh).
        self._clear_z = self.ground_z + rest_height + _TOUCHDOWN_HEIGHT + 1e-6
        self._clear_above = math.inf  # _clear_z when the land detector can be skipped there
        self._refresh()
        self._read()

    # ------------------------------------------- inputs of the compiled step (sim.fleet)
    @property
    def mode(self) -> str:
        """The flight mode (see the module docstring)."""
        return self._mode

    @mode.setter
    def mode(self, value: str) -> None:
        self._mode = value
        self._refresh()

    @property
    def landed(self) -> bool:
        return self._landed

    @landed.setter
    def landed(self, value: bool) -> None:
        self._landed = bool(value)
        self._refresh()

    @property
    def wind(self) -> tuple:
        """Air velocity at the vehicle (m/s, ENU), set by the world."""
        return self._wind

    @wind.setter
    def wind(self, value) -> None:
        self._wind = value
        k = fleet.ROW_TAIL + 3
        self._row[k : k + 3] = value

    @property
    def t_armed(self) -> float:
        """Seconds flown armed and out of idle (the battery model's clock)."""
        return float(self._row[fleet.ROW_T_ARMED])

    @t_armed.setter
    def t_armed(self, value: float) -> None:
        self._row[fleet.ROW_T_ARMED] = value

    def _refresh(self) -> None:
        """The row's mode and landed inputs, and the height above which the step skips
        the land detector, after a change of mode or landed (rare: commands, touchdown),
        so that the per-step path does not test them."""
        mode, landed = self._mode, self._landed
        r = self._row
        r[fleet.ROW_TAIL] = (
            fleet.MODE_DISARMED
            if mode == "disarmed"
            else (fleet.MODE_IDLE if mode == "idle" else fleet.MODE_ACTIVE)
        )
        r[fleet.ROW_TAIL + 1] = 1.0 if landed else 0.0
        # What _landing_logic does above _clear_z when not landed, with a ground and out of
        # takeoff, is to zero _rest_time (h >= _TOUCHDOWN_HEIGHT even after rounding,
        # thanks to the 1e-6 in _clear_z).
        skip = not landed and mode != "takeoff" and self.has_ground
        self._clear_above = self._clear_z if skip else math.inf

    # ----------------------------------------------------------------- state
    def _read(self) -> None:
        c = self.client
        pos, q = p.getBasePositionAndOrientation(self.body, physicsClientId=c)
        lin, ang = p.getBaseVelocity(self.body, physicsClientId=c)
        self._pos, self._quat, self._lin, self._ang = pos, q, lin, ang

    @property
    def true_state(self) -> VehicleState:
        """Ground truth from the physics engine, now."""
        self._read()
        return self._make_state(self.t, self._pos, self._quat, self._lin, self._ang)

    @staticmethod
    def _make_state(t, pos, q, lin, ang) -> VehicleState:
        R = quat_to_matrix(*q)
        wx, wy, wz = ang
        wb = (
            R[0] * wx + R[3] * wy + R[6] * wz,
            R[1] * wx + R[4] * wy + R[7] * wz,
            R[2] * wx + R[5] * wy + R[8] * wz,
        )
        return VehicleState(
            t=t,
            pos=np.array(pos, dtype=float),
            vel=np.array(lin, dtype=float),
            quat_xyzw=np.array(q, dtype=float),
            rpy=np.array(quat_to_rpy(*q)),
            omega_body=np.array(wb),
        )

    def estimated_state(self) -> VehicleState:
        """What the autopilot's estimator reports: sampled at ``noise.rate``, with noise.

        The noise is drawn when the sample is taken (so the random sequence does not
        depend on how often this is called); the record is built on demand.
        """
        if self._estimate is None:
            if self._est_raw is None:
                self._sample_estimate()
            t, pos, q, lin, ang, z = self._est_raw
            truth = self._make_state(t, pos, q, lin, ang)
            self._estimate = noisy_state(truth, self.noise, z)
        return self._estimate

    def _sample_estimate(self) -> None:
        k = self._noise_next
        if k == len(self._noise):
            # One draw per 64 samples: the generator yields the same stream as 64 draws
            # of 12 (only this method uses it), and a draw costs ~1 µs of call overhead.
            self._noise = self.rng.standard_normal((_NOISE_BLOCK, 12))
            k = 0
        self._noise_next = k + 1
        self._est_raw = (self.t, self._pos, self._quat, self._lin, self._ang, self._noise[k])
        self._estimate = None

    @property
    def estimate_period(self) -> float:
        """Seconds between estimate samples (the rate rounded to whole physics steps)."""
        return self._est_period * self.dt

    @property
    def armed(self) -> bool:
        return self.mode != "disarmed"

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE number: on ground, in air, taking off, landing."""
        if self.landed:
            return LANDED_STATE["on_ground"]
        if self.mode == "takeoff":
            return LANDED_STATE["takeoff"]
        if self.mode == "land":
            return LANDED_STATE["landing"]
        return LANDED_STATE["in_air"]

    @property
    def battery_voltage(self) -> float:
        """A simple figure: linear discharge from 4.2 to 3.5 V per cell over the endurance."""
        frac = max(0.0, 1.0 - self.t_armed / self.airframe.endurance)
        return self.airframe.battery_cells * (3.5 + 0.7 * frac)

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.t_armed / self.airframe.endurance)

    @property
    def rpm(self) -> tuple:
        return tuple(self.motors.rpm)

    # ------------------------------------------------------------ commands
    def arm(self) -> bool:
        """Arm: on the ground the rotors go to idle; in the air it holds position."""
        if self.armed:
            return True
        self._read()
        yaw = quat_to_rpy(*self._quat)[2]
        self.control.reset(yaw)
        if self.landed:
            self.mode = "idle"
        else:
            self._hold_here()
        return True

    def disarm(self) -> bool:
        """Disarm: rotor commands go to zero (in the air this is a fall)."""
        self.mode = "disarmed"
        return True

    def _hold_here(self, at_setpoint: bool = False) -> None:
        """Position hold where the vehicle is (or, ``at_setpoint``, at the position
        setpoint being flown)."""
        self._read()
        c = self.control
        c.v_up_limit = c.v_up_max
        c.v_down_limit = c.v_down_max
        if at_setpoint:
            sp = c.pos_sp
            self._set_position((float(sp[0]), float(sp[1]), float(sp[2])), None)
        else:
            self._set_position(self._pos, None)
        self.mode = "hold"

    def _set_position(self, pos, yaw) -> None:
        c = self.control
        c.pos_sp = [pos[0], pos[1], pos[2]]
        c.pos_ctrl = [True, True, True]
        c.vel_sp = [0.0, 0.0, 0.0]
        c.acc_ff = [0.0, 0.0, 0.0]
        c.yaw_rate_sp = 0.0
        if yaw is not None:
            c.yaw_sp = yaw

    def hold(self) -> bool:
        """Position hold at the current position and heading."""
        return self._hold(at_setpoint=False)

    def _hold(self, at_setpoint: bool) -> bool:
        if not self.armed:
            log.warning("vehicle %d: hold rejected, not armed", self.index)
            return False
        self._hold_here(at_setpoint)
        return True

    def hold_setpoint(self) -> bool:
        """Position hold at the position setpoint being flown (e.g. a takeoff's target).

        PX4 loiters at the takeoff setpoint once the climb is within its acceptance
        radius (navigator/takeoff.cpp, ``setLoiterItemFromCurrentPositionSetpoint``), and
        ArduCopter holds its takeoff target: a hold *here* would stop short of the
        altitude asked by that radius.
        """
        return self._hold(at_setpoint=True)

    def set_position_setpoint(self, p_enu, yaw: float | None = None) -> bool:
        """Fly to a world position (ENU); returns False (and logs) on a bad setpoint."""
        pos = _finite(p_enu, 3, "position")
        if pos is None or (yaw is not None and not math.isfinite(yaw)):
            return False
        if not self.armed:
            log.warning("vehicle %d: position setpoint rejected, not armed", self.index)
            return False
        self.control.v_up_limit = self.control.v_up_max
        self.control.v_down_limit = self.control.v_down_max
        self._set_position(pos, yaw)
        self.mode = "position"
        return True

    def set_velocity_setpoint(
        self,
        v_enu,
        yaw: float | None = None,
        yaw_rate: float | None = None,
        accel_ff=None,
    ) -> bool:
        """Track a world velocity (ENU) with heading ``yaw`` or heading rate ``yaw_rate``.

        With neither, the heading is held. ``accel_ff`` (m/s², ENU) is added to the
        velocity loop's output. Returns False (and logs) on a non-finite setpoint,
        which leaves the previous setpoint in force.
        """
        vel = _finite(v_enu, 3, "velocity")
        if vel is None:
            return False
        ff = (0.0, 0.0, 0.0) if accel_ff is None else _finite(accel_ff, 3, "accel_ff")
        if ff is None:
            return False
        for name, val in (("yaw", yaw), ("yaw_rate", yaw_rate)):
            if val is not None and not math.isfinite(val):
                log.warning("rejected %s %r", name, val)
                return False
        if not self.armed:
            log.warning("vehicle %d: velocity setpoint rejected, not armed", self.index)
            return False
        c = self.control
        c.pos_ctrl = [False, False, False]
        c.vel_sp = list(vel)
        c.acc_ff = list(ff)
        c.v_up_limit = c.v_up_max
        c.v_down_limit = c.v_down_max
        if yaw is not None:
            c.yaw_sp = yaw
            c.yaw_rate_sp = 0.0 if yaw_rate is None else yaw_rate
        else:
            c.yaw_rate_sp = 0.0 if yaw_rate is None else yaw_rate
        self.mode = "velocity"
        return True

    def takeoff(self, altitude: float) -> bool:
        """Climb (at the airframe's takeoff speed) to ``altitude`` above ground, then hold.

        Arms the vehicle if needed.
        """
        if not math.isfinite(altitude) or altitude <= 0.0:
            log.warning("vehicle %d: takeoff altitude %r rejected", self.index, altitude)
            return False
        self.arm()
        self._read()
        alt = self.ground_z + altitude
        self._set_position((self._pos[0], self._pos[1], alt), None)
        self.control.v_up_limit = self.airframe.limits.takeoff_speed
        self._takeoff_alt = alt
        self.mode = "takeoff"
        return True

    def land(self) -> bool:
        """Descend at the airframe's land speed holding x, y; disarm on touchdown."""
        if not self.armed:
            return False
        self._read()
        c = self.control
        c.pos_sp = [self._pos[0], self._pos[1], self._pos[2]]
        c.pos_ctrl = [True, True, False]
        ls = self.airframe.limits.land_speed
        c.vel_sp = [0.0, 0.0, -ls]
        c.acc_ff = [0.0, 0.0, 0.0]
        c.yaw_rate_sp = 0.0
        c.v_down_limit = ls
        self.mode = "land"
        return True

    # ------------------------------------------------------------ hot path
    def _pre_step(self) -> None:
        """Read the state, run the inner loop and the rotors, apply the wrench.

        Hand-inlined (quaternion to matrix, module functions bound to globals): this
        runs every step for every vehicle and Python call overhead is its main cost.
        """
        c = self.client
        body = self.body
        pos, q = _get_pose(body, c)  # positional: keyword parsing costs ~0.3 µs a call
        lin, ang = _get_velocity(body, c)
        self._pos, self._quat, self._lin, self._ang = pos, q, lin, ang
        self._steps += 1
        if self._steps % self._est_period == 0:
            self._sample_estimate()
        px, py, pz = pos
        vx, vy, vz = lin
        x, y, z, w = q
        xx, yy, zz = x * x, y * y, z * z
        xy, xz, yz = x * y, x * z, y * z
        wx_, wy_, wz_ = w * x, w * y, w * z
        r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz_), 2.0 * (xz + wy_)
        r10, r11, r12 = 2.0 * (xy + wz_), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx_)
        r20, r21, r22 = 2.0 * (xz - wy_), 2.0 * (yz + wx_), 1.0 - 2.0 * (xx + yy)
        if not self.landed or pz - self._airborne_z > 0.0:
            self._landing_logic(pz, vx, vy, vz)
        mode = self.mode
        motors = self.motors
        if mode == "disarmed":
            cmd = (0.0, 0.0, 0.0, 0.0)
        elif mode == "idle":
            i = self.airframe.idle_rpm
            cmd = (i, i, i, i)
        else:
            self.t_armed += self.dt
            wx, wy, wz = ang
            # body rates ω_b = Rᵀ ω_world
            bx = r00 * wx + r10 * wy + r20 * wz
            by = r01 * wx + r11 * wy + r21 * wz
            bz = r02 * wx + r12 * wy + r22 * wz
            ctl = self.control
            ctl.freeze_integrators = self.landed
            R = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
            cmd = ctl.update(px, py, pz, vx, vy, vz, R, bx, by, bz)
        height = pz - self.ground_z if self._use_ground_effect else None
        T, tx, ty, tz = motors.step(cmd[0], cmd[1], cmd[2], cmd[3], height)
        fx, fy, fz = T * r02, T * r12, T * r22
        if self.drag:
            # Rotor drag (Foerster 2015): linear in the body airspeed and in Σω.
            m = motors.rpm
            s = (m[0] + m[1] + m[2] + m[3]) * RPM_TO_RAD
            kxy = self._drag_xy * s
            kz = self._drag_z * s
            wind = self.wind
            ax, ay, az = vx - wind[0], vy - wind[1], vz - wind[2]
            ux = kxy * (r00 * ax + r10 * ay + r20 * az)
            uy = kxy * (r01 * ax + r11 * ay + r21 * az)
            uz = kz * (r02 * ax + r12 * ay + r22 * az)
            fx += r00 * ux + r01 * uy + r02 * uz
            fy += r10 * ux + r11 * uy + r12 * uz
            fz += r20 * ux + r21 * uy + r22 * uz
        # The world-frame torque R τ_b (LINK_FRAME torques are not reliable in PyBullet).
        wtx = r00 * tx + r01 * ty + r02 * tz
        wty = r10 * tx + r11 * ty + r12 * tz
        wtz = r20 * tx + r21 * ty + r22 * tz
        _apply_force(body, -1, (fx, fy, fz), pos, _WORLD_FRAME, c)
        _apply_torque(body, -1, (wtx, wty, wtz), _WORLD_FRAME, c)

    # -------------------------------------------- hot path, compiled fleet (sim.fleet)
    # World.step reads the body into the row and runs the land detector inline (its
    # branch on _clear_above); the kernel does the rest, from the row.

    def _landing_logic(self, pz: float, vx: float, vy: float, vz: float) -> None:
        h = pz - self.ground_z - self.rest_height
        if self.landed:
            if h > _AIRBORNE_HEIGHT:
                self.landed = False
                self._rest_time = 0.0
            return
        if not self.has_ground:
            return
        # Like PX4's land detector: near the ground, slow, and not carrying its weight.
        if (
            h < _TOUCHDOWN_HEIGHT
            and vx * vx + vy * vy + vz * vz < _TOUCHDOWN_SPEED**2
            and (self.mode in ("disarmed", "idle") or self.control.thrust < self._low_thrust)
        ):
            self._rest_time += self.dt
            if self._rest_time >= _TOUCHDOWN_TIME:
                self.landed = True
                if self.mode == "land":
                    self.mode = "disarmed"
        else:
            self._rest_time = 0.0
        if self.mode == "takeoff" and abs(pz - self._takeoff_alt) < _TAKEOFF_DONE:
            self.mode = "hold"

    def _post_step(self, t: float) -> None:
        self.t = t
