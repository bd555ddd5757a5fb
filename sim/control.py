"""A PX4-like cascaded multicopter controller, in plain floats.

    position P  ->  velocity PID (+ accel feed-forward), acceleration limits
      ->  thrust vector f = m (a_sp + g ẑ), tilt and thrust limits (vertical first)
      ->  attitude: body z along f, heading ψ_sp        (PX4 bodyzToAttitude)
      ->  attitude P on the rotation error e_R = ½ (R_dᵀR - RᵀR_d)^∨  (Lee et al. 2010)
      ->  body-rate PID, τ = J α_sp + ω × Jω
      ->  mixer with desaturation (roll/pitch before yaw, thrust shifted to fit)
      ->  rotor speed commands.

Every gain is an acceleration gain (1/s, 1/s²), so the same numbers fly any
airframe; mass and inertia scale them. Per-axis position control lets PX4-style
mixed setpoints through (land: hold x, y; descend at a speed in z).
The loop runs every physics step; nothing here allocates numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

from sim.airframes import Airframe, G

__all__ = ["InnerLoop"]

_TWO_PI = 2.0 * math.pi
_YAW_LEAD = 0.6  # rad

# The mutable state of the loop lives in one float row (the world stacks the rows of
# all its vehicles so that `sim.fleet` steps them in one call): name -> (slot, size).
# Keep in step with sim.fleet.SLOTS (tests/test_sim_fleet.py checks).
_SLOTS = {
    "pos_sp": (0, 3),
    "pos_ctrl": (3, 3),
    "vel_sp": (6, 3),
    "acc_ff": (9, 3),
    "yaw_sp": (12, 1),
    "yaw_rate_sp": (13, 1),
    "v_up_limit": (14, 1),
    "v_down_limit": (15, 1),
    "freeze_integrators": (16, 1),
    "i_vel": (17, 3),
    "i_rate": (20, 3),
    "v_prev": (23, 3),
    "w_prev": (27, 3),
    "thrust": (31, 1),
    "tilt_saturated": (32, 1),
}
_NX = 33
_BOOL = ("freeze_integrators", "tilt_saturated")


def _float_slot(i: int):
    def get(self):
        return float(self._x[i])

    def set(self, value):
        self._x[i] = value

    return property(get, set)


def _bool_slot(i: int):
    def get(self):
        return bool(self._x[i])

    def set(self, value):
        self._x[i] = 1.0 if value else 0.0

    return property(get, set)


def _vector_slot(i: int, n: int, kind=float):
    def get(self):
        return [kind(v) for v in self._x[i : i + n].tolist()]

    def set(self, value):
        self._x[i : i + n] = [float(v) for v in value]

    return property(get, set)


def _optional_slot(i: int):
    # (x, y, z) or None; slot i + 3 says whether it is set.
    def get(self):
        x = self._x
        return tuple(x[i : i + 3].tolist()) if x[i + 3] else None

    def set(self, value):
        if value is None:
            self._x[i + 3] = 0.0
        else:
            self._x[i : i + 3] = value
            self._x[i + 3] = 1.0

    return property(get, set)


class InnerLoop:
    """Setpoints are attributes; :meth:`update` returns four rotor speed commands (RPM).

    The setpoints, integrators and outputs are stored in ``state`` (a float row of
    ``_NX`` slots; by default a private one, in a world a row of the fleet's array).
    """

    pos_sp = _vector_slot(0, 3)
    pos_ctrl = _vector_slot(3, 3, bool)
    vel_sp = _vector_slot(6, 3)
    acc_ff = _vector_slot(9, 3)
    yaw_sp = _float_slot(12)
    yaw_rate_sp = _float_slot(13)
    v_up_limit = _float_slot(14)
    v_down_limit = _float_slot(15)
    freeze_integrators = _bool_slot(16)
    i_vel = _vector_slot(17, 3)
    i_rate = _vector_slot(20, 3)
    v_prev = _optional_slot(23)
    w_prev = _optional_slot(27)
    thrust = _float_slot(31)
    tilt_saturated = _bool_slot(32)

    def __init__(self, airframe: Airframe, dt: float, state: np.ndarray | None = None) -> None:
        self._x = np.zeros(_NX) if state is None else state
        af = self.airframe = airframe
        self.dt = dt
        lim = af.limits
        g = af.gains
        self.m = af.mass
        self.Jx, self.Jy, self.Jz = af.inertia
        self.kp_pos = g.pos_p
        self.kp_vel, self.ki_vel, self.kd_vel = g.vel_p, g.vel_i, g.vel_d
        self.kp_att = g.att_p
        self.kp_rate, self.ki_rate, self.kd_rate = g.rate_p, g.rate_i, g.rate_d
        self.v_xy_max = lim.max_velocity_xy
        self.v_up_max = lim.max_velocity_up
        self.v_down_max = lim.max_velocity_down
        self.a_xy_max = lim.max_accel_xy
        self.a_up_max = lim.max_accel_up
        self.a_down_max = lim.max_accel_down
        self.tan_tilt = math.tan(math.radians(lim.max_tilt_deg))
        self.rate_rp_max = math.radians(lim.max_rate_rp_deg)
        self.rate_y_max = math.radians(lim.max_rate_yaw_deg)
        # Keep 10 % of the rotors' thrust for attitude control.
        self.T_max = 0.9 * af.max_thrust
        self.T_min = 0.1 * af.weight
        kf = af.kf
        self.kf = kf
        self.f_min = kf * af.idle_rpm**2
        self.f_max = kf * af.max_rpm**2
        self.idle_rpm = af.idle_rpm
        self._vel_d = any(self.kd_vel)
        self._rate_d = any(self.kd_rate)
        # Mixer: the X layout's thrust, roll, pitch and yaw patterns are orthogonal, so
        # f_i = T/4 + τx·y_i/Σy² - τy·x_i/Σx² + τz·d_i/(4 km/kf).
        xy = af.motor_xy
        sx = sum(x * x for x, _ in xy)
        sy = sum(y * y for _, y in xy)
        self.mix_roll = tuple(y / sy for _, y in xy)
        self.mix_pitch = tuple(-x / sx for x, _ in xy)
        self.mix_yaw = tuple(d / (4.0 * af.km / kf) for d in af.motor_dir)
        self.reset()

    def reset(self, yaw: float = 0.0) -> None:
        """Zero the integrators and set a velocity-zero setpoint holding heading ``yaw``."""
        self.pos_sp = [0.0, 0.0, 0.0]
        self.pos_ctrl = [False, False, False]
        self.vel_sp = [0.0, 0.0, 0.0]
        self.acc_ff = [0.0, 0.0, 0.0]
        self.yaw_sp = yaw
        self.yaw_rate_sp = 0.0
        self.v_up_limit = self.v_up_max
        self.v_down_limit = self.v_down_max
        self.freeze_integrators = False
        self.i_vel = [0.0, 0.0, 0.0]
        self.i_rate = [0.0, 0.0, 0.0]
        self.v_prev = None
        self.w_prev = None
        self.thrust = 0.0  # last commanded collective thrust (N), for the land detector
        self.tilt_saturated = False

    def update(
        self,
        px: float,
        py: float,
        pz: float,
        vx: float,
        vy: float,
        vz: float,
        R: tuple,
        wx: float,
        wy: float,
        wz: float,
    ) -> tuple[float, float, float, float]:
        """One control step. R: body-to-world rotation, row major; ω in body axes (rad/s).

        Hand-inlined (no helper calls for clipping): it runs every physics step for
        every vehicle, and Python's call overhead is most of its cost.
        """
        dt = self.dt
        m = self.m
        # The state row as Python floats (one conversion), written back once at the end.
        st = self._x.tolist()
        # --- position P -> velocity setpoint (per axis) ---
        vsx, vsy, vsz = st[6], st[7], st[8]
        pcx, pcy, pcz = st[3], st[4], st[5]
        if pcx or pcy or pcz:
            kp = self.kp_pos
            if pcx:
                vsx += kp[0] * (st[0] - px)
            if pcy:
                vsy += kp[1] * (st[1] - py)
            if pcz:
                vsz += kp[2] * (st[2] - pz)
        h2 = vsx * vsx + vsy * vsy
        vmax = self.v_xy_max
        if h2 > vmax * vmax:
            s = vmax / math.sqrt(h2)
            vsx *= s
            vsy *= s
        lim = st[14]
        if vsz > lim:
            vsz = lim
        else:
            lim = -st[15]
            if vsz < lim:
                vsz = lim
        # --- velocity PID -> acceleration setpoint ---
        ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
        kvx, kvy, kvz = self.kp_vel
        ivx, ivy, ivz = st[17], st[18], st[19]
        ffx, ffy, ffz = st[9], st[10], st[11]
        ax = kvx * ex + ivx + ffx
        ay = kvy * ey + ivy + ffy
        az = kvz * ez + ivz + ffz
        if self._vel_d:
            kd = self.kd_vel
            if st[26]:
                ux, uy, uz = st[23], st[24], st[25]
                ax -= kd[0] * (vx - ux) / dt
                ay -= kd[1] * (vy - uy) / dt
                az -= kd[2] * (vz - uz) / dt
            st[23:27] = vx, vy, vz, 1.0
        h2 = ax * ax + ay * ay
        amax = self.a_xy_max
        sat_xy = h2 > amax * amax
        if sat_xy:
            s = amax / math.sqrt(h2)
            ax *= s
            ay *= s
        sat_z = True
        if az > self.a_up_max:
            az = self.a_up_max
        elif az < -self.a_down_max:
            az = -self.a_down_max
        else:
            sat_z = False
        # --- thrust vector with tilt and thrust limits, vertical first ---
        fx, fy, fz = m * ax, m * ay, m * (az + G)
        T_max = self.T_max
        if fz < self.T_min:
            fz = self.T_min
        elif fz > T_max:
            fz = T_max
        h2 = fx * fx + fy * fy
        h_max = fz * self.tan_tilt
        h_thr2 = T_max * T_max - fz * fz
        if h_thr2 < h_max * h_max:
            h_max = math.sqrt(h_thr2) if h_thr2 > 0.0 else 0.0
        tilt_sat = h2 > h_max * h_max
        if tilt_sat:
            s = h_max / math.sqrt(h2)
            fx *= s
            fy *= s
        st[32] = 1.0 if tilt_sat else 0.0
        # Conditional integration (anti-windup): no integration into a saturated output.
        freeze = st[16]
        if not freeze:
            ki = self.ki_vel
            if not (sat_xy or tilt_sat):
                ivx += ki[0] * ex * dt
                ivx = amax if ivx > amax else (-amax if ivx < -amax else ivx)
                ivy += ki[1] * ey * dt
                ivy = amax if ivy > amax else (-amax if ivy < -amax else ivy)
            if not sat_z:
                ivz += ki[2] * ez * dt
                lim = self.a_up_max
                if ivz > lim:
                    ivz = lim
                elif ivz < -self.a_down_max:
                    ivz = -self.a_down_max
            st[17:20] = ivx, ivy, ivz
        # --- attitude: body z along f, heading yaw_sp ---
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
        ymax = self.rate_y_max
        yr = st[13]
        if yr > ymax:
            yr = ymax
        elif yr < -ymax:
            yr = -ymax
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        # The heading target runs at most _YAW_LEAD rad ahead of the heading, so a
        # large yaw step never makes a large (or 180°, singular) attitude error.
        yaw = math.atan2(r10, r00)
        e = (st[12] + yr * dt - yaw + math.pi) % _TWO_PI - math.pi
        if e > _YAW_LEAD or e < -_YAW_LEAD:
            e = _YAW_LEAD if e > 0 else -_YAW_LEAD
            if yr:  # a rate command cannot outrun the vehicle
                st[12] = yaw + e
        else:
            st[12] += yr * dt
        psi = yaw + e
        cy, sy = math.cos(psi), math.sin(psi)
        # b2 = b3 × (cos ψ, sin ψ, 0), normalised; b1 = b2 × b3
        b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        # e_R = ½ (R_dᵀR - RᵀR_d)^∨ with body axes e_x, e_y, e_z the columns of R.
        erx = 0.5 * ((b3x * r01 + b3y * r11 + b3z * r21) - (b2x * r02 + b2y * r12 + b2z * r22))
        ery = 0.5 * ((b1x * r02 + b1y * r12 + b1z * r22) - (b3x * r00 + b3y * r10 + b3z * r20))
        erz = 0.5 * ((b2x * r00 + b2y * r10 + b2z * r20) - (b1x * r01 + b1y * r11 + b1z * r21))
        kax, kay, kaz = self.kp_att
        rmax = self.rate_rp_max
        # Rate setpoint, with the heading rate fed forward through Rᵀẑ.
        qx = -kax * erx + yr * r20
        qx = rmax if qx > rmax else (-rmax if qx < -rmax else qx)
        qy = -kay * ery + yr * r21
        qy = rmax if qy > rmax else (-rmax if qy < -rmax else qy)
        qz = -kaz * erz + yr * r22
        qz = ymax if qz > ymax else (-ymax if qz < -ymax else qz)
        # --- collective thrust: f projected on the current body z ---
        T = fx * r02 + fy * r12 + fz * r22
        if T < 0.0:
            T = 0.0
        st[31] = T
        # --- body-rate PID -> torque ---
        krx, kry, krz = self.kp_rate
        irx, iry, irz = st[20], st[21], st[22]
        dx, dy, dz = qx - wx, qy - wy, qz - wz
        alx = krx * dx + irx
        aly = kry * dy + iry
        alz = krz * dz + irz
        if self._rate_d:
            kdr = self.kd_rate
            if st[30]:
                ox, oy, oz = st[27], st[28], st[29]
                alx -= kdr[0] * (wx - ox) / dt
                aly -= kdr[1] * (wy - oy) / dt
                alz -= kdr[2] * (wz - oz) / dt
            st[27:31] = wx, wy, wz, 1.0
        if not freeze:
            ki = self.ki_rate
            irx += ki[0] * dx * dt
            irx = 5.0 if irx > 5.0 else (-5.0 if irx < -5.0 else irx)
            iry += ki[1] * dy * dt
            iry = 5.0 if iry > 5.0 else (-5.0 if iry < -5.0 else iry)
            irz += ki[2] * dz * dt
            irz = 2.0 if irz > 2.0 else (-2.0 if irz < -2.0 else irz)
            st[20:23] = irx, iry, irz
        self._x[:] = st
        Jx, Jy, Jz = self.Jx, self.Jy, self.Jz
        # τ = J α + ω × Jω
        tx = Jx * alx + (Jz - Jy) * wy * wz
        ty = Jy * aly + (Jx - Jz) * wz * wx
        tz = Jz * alz + (Jy - Jx) * wx * wy
        return self.mix(T, tx, ty, tz)

    def mix(self, T: float, tx: float, ty: float, tz: float) -> tuple[float, float, float, float]:
        """Rotor speeds (RPM) for a body wrench, desaturated PX4-style.

        Roll and pitch are kept (scaled down only if their spread alone exceeds the
        rotor range), collective thrust is shifted to fit them, and yaw gets whatever
        headroom is left.
        """
        fmin, fmax = self.f_min, self.f_max
        mr, mp, my = self.mix_roll, self.mix_pitch, self.mix_yaw
        r0 = mr[0] * tx + mp[0] * ty
        r1 = mr[1] * tx + mp[1] * ty
        r2 = mr[2] * tx + mp[2] * ty
        r3 = mr[3] * tx + mp[3] * ty
        base = T * 0.25
        y0, y1, y2, y3 = my[0] * tz, my[1] * tz, my[2] * tz, my[3] * tz
        f0, f1, f2, f3 = base + r0 + y0, base + r1 + y1, base + r2 + y2, base + r3 + y3
        kf = self.kf
        if min(f0, f1, f2, f3) >= fmin and max(f0, f1, f2, f3) <= fmax:
            # within the rotors' range: the exact inverse
            return (
                math.sqrt(f0 / kf) if f0 > 0.0 else 0.0,
                math.sqrt(f1 / kf) if f1 > 0.0 else 0.0,
                math.sqrt(f2 / kf) if f2 > 0.0 else 0.0,
                math.sqrt(f3 / kf) if f3 > 0.0 else 0.0,
            )
        lo = min(r0, r1, r2, r3)
        hi = max(r0, r1, r2, r3)
        span = fmax - fmin
        if hi - lo > span:
            s = span / (hi - lo)
            r0, r1, r2, r3 = r0 * s, r1 * s, r2 * s, r3 * s
            lo *= s
            hi *= s
        if base < fmin - lo:
            base = fmin - lo
        elif base > fmax - hi:
            base = fmax - hi
        f0, f1, f2, f3 = base + r0, base + r1, base + r2, base + r3
        k = 1.0
        for f, y in ((f0, y0), (f1, y1), (f2, y2), (f3, y3)):
            if y > 0.0 and f + y > fmax:
                k = min(k, (fmax - f) / y)
            elif y < 0.0 and f + y < fmin:
                k = min(k, (fmin - f) / y)
        if k < 0.0:
            k = 0.0
        return (
            math.sqrt(max(f0 + k * y0, 0.0) / kf),
            math.sqrt(max(f1 + k * y1, 0.0) / kf),
            math.sqrt(max(f2 + k * y2, 0.0) / kf),
            math.sqrt(max(f3 + k * y3, 0.0) / kf),
        )
