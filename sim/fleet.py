"""The inner loops, rotors and rotor drag of every vehicle of a world in one compiled call.

Per physics step the world reads each body's state from Bullet (two calls a
vehicle: PyBullet has no batched getter), runs the per-vehicle flight-mode logic
in Python, then calls :func:`fleet_step` once for all vehicles, and applies the
returned wrenches (two calls a vehicle). :func:`fleet_step` is the same
arithmetic, in the same order, as `sim.control.InnerLoop.update` + `mix`,
`sim.motors.Motors.step` and the force/torque lines of `sim.drone.Vehicle._pre_step`
(which stay the readable reference and the fallback without numba); each
vehicle's controller state, rotor speeds, inputs and wrench live in one row of
the world's (N, ROW) array, whose slices back each `InnerLoop`'s attributes,
`Motors.rpm` and the vehicle's mode, landed and wind inputs, so the Python
objects and the kernel never disagree.
:func:`pair_candidates` is the safety monitor's broad phase over the same inputs
(the vehicle pairs close enough to change a truth figure, `sim.safety`).

Compiled once (explicit signature, cached in ``__pycache__``) at import, never in
the stepping loop.
"""

from __future__ import annotations

import math

import numpy as np

from sim.airframes import Airframe, G
from sim.motors import _GROUND_EFFECT_MIN_H, RPM_TO_RAD

try:
    import numba
except ImportError:  # pragma: no cover - the Python reference runs instead
    numba = None

__all__ = [
    "AVAILABLE",
    "NX",
    "ROW",
    "ROW_RPM",
    "ROW_OUT",
    "ROW_IN",
    "IN_COLS",
    "ROW_TAIL",
    "TAIL_COLS",
    "ROW_T_ARMED",
    "SLOTS",
    "fleet_params",
    "fleet_step",
    "pair_candidates",
]

AVAILABLE = numba is not None

# Controller state slots of a row (see sim.control.InnerLoop).
SLOTS = {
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
    "v_prev": (23, 3),  # valid if slot 26 is 1
    "w_prev": (27, 3),  # valid if slot 30 is 1
    "thrust": (31, 1),
    "tilt_saturated": (32, 1),
}
NX = 33
# A world keeps everything the kernel reads and writes for vehicle i in one float row
# ``S[i]`` of ROW columns, so that a step passes two arrays (the numba dispatcher costs
# ~60 ns an argument) and the world writes Bullet's state straight into it:
#   [0, NX)                 controller state (SLOTS; InnerLoop's attributes are views)
#   [ROW_RPM, +4)           rotor speeds (Motors.rpm is a view)
#   [ROW_OUT, +6)           out: world force, world torque
#   [ROW_IN, +IN_COLS)      in, from Bullet every step: pos 3, quat xyzw 4, lin 3, ang 3
#   [ROW_TAIL, +TAIL_COLS)  in, set by the vehicle when they change: mode code, landed
#                           (freezes the integrators), ground z if ground effect else NaN,
#                           wind 3
#   ROW_T_ARMED             armed time, s (the kernel adds dt each active step)
ROW_RPM = NX
ROW_OUT = ROW_RPM + 4
ROW_IN = ROW_OUT + 6
IN_COLS = 13
ROW_TAIL = ROW_IN + IN_COLS
TAIL_COLS = 6
ROW_T_ARMED = ROW_TAIL + TAIL_COLS
ROW = ROW_T_ARMED + 1
MODE_DISARMED, MODE_IDLE, MODE_ACTIVE = 0.0, 1.0, 2.0


def fleet_params(airframe: Airframe, dt: float, drag: bool) -> np.ndarray:
    """The constants of the kernel for one airframe (what InnerLoop/Motors/Vehicle hold)."""
    from sim.control import InnerLoop  # noqa: PLC0415 (control imports this module)

    c = InnerLoop(airframe, dt)
    af = airframe
    xy = af.motor_xy
    vals = [
        dt, c.m, c.Jx, c.Jy, c.Jz, *c.kp_pos, *c.kp_vel, *c.ki_vel, *c.kd_vel, *c.kp_att,
        *c.kp_rate, *c.ki_rate, *c.kd_rate, c.v_xy_max, c.a_xy_max, c.a_up_max, c.a_down_max,
        c.tan_tilt, c.rate_rp_max, c.rate_y_max, c.T_max, c.T_min, c.kf, c.f_min, c.f_max,
        float(c._vel_d), float(c._rate_d), *c.mix_roll, *c.mix_pitch, *c.mix_yaw,
        af.idle_rpm, af.max_rpm, 1.0 - math.exp(-dt / af.motor_tau_up),
        1.0 - math.exp(-dt / af.motor_tau_down), *(x for x, _ in xy), *(y for _, y in xy),
        *af.motor_dir, af.ground_effect_coeff, _GROUND_EFFECT_MIN_H * af.prop_radius,
        af.prop_radius, af.km, -af.drag_xy, -af.drag_z, RPM_TO_RAD, G, float(drag),
    ]  # fmt: skip
    assert len(vals) == 80  # the indices of _kernel
    return np.array(vals, dtype=float)


def _kernel(P, S):  # noqa: C901 - one transcription of the reference, in order
    """For each vehicle i: inner loop (if active), rotors, rotor drag, world wrench, all
    in row ``S[i]`` (see ROW)."""
    dt, m, Jx, Jy, Jz = P[0], P[1], P[2], P[3], P[4]
    v_xy_max, amax, a_up_max, a_down_max = P[29], P[30], P[31], P[32]
    tan_tilt, rmax, ymax, T_max, T_min = P[33], P[34], P[35], P[36], P[37]
    kf, fmin, fmax = P[38], P[39], P[40]
    vel_d, rate_d = P[41] != 0.0, P[42] != 0.0
    idle, mx, au, ad = P[55], P[56], P[57], P[58]
    ge_coeff, ge_h_min, prop_radius, km = P[71], P[72], P[73], P[74]
    drag_xy, drag_z, rpm_to_rad, g = P[75], P[76], P[77], P[78]
    drag = P[79] != 0.0
    two_pi = 2.0 * math.pi
    for i in range(S.shape[0]):
        x = S[i]
        b = ROW_IN
        px, py, pz = x[b + 0], x[b + 1], x[b + 2]
        qx_, qy_, qz_, qw_ = x[b + 3], x[b + 4], x[b + 5], x[b + 6]
        vx, vy, vz = x[b + 7], x[b + 8], x[b + 9]
        mode = x[ROW_TAIL]
        # quaternion -> rotation matrix (as Vehicle._pre_step)
        xx, yy, zz = qx_ * qx_, qy_ * qy_, qz_ * qz_
        xy_, xz, yz = qx_ * qy_, qx_ * qz_, qy_ * qz_
        wx_, wy_, wz_ = qw_ * qx_, qw_ * qy_, qw_ * qz_
        r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy_ - wz_), 2.0 * (xz + wy_)
        r10, r11, r12 = 2.0 * (xy_ + wz_), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx_)
        r20, r21, r22 = 2.0 * (xz - wy_), 2.0 * (yz + wx_), 1.0 - 2.0 * (xx + yy)
        if mode == MODE_DISARMED:
            c0 = c1 = c2 = c3 = 0.0
        elif mode == MODE_IDLE:
            c0 = c1 = c2 = c3 = idle
        else:
            awx, awy, awz = x[b + 10], x[b + 11], x[b + 12]
            wx = r00 * awx + r10 * awy + r20 * awz
            wy = r01 * awx + r11 * awy + r21 * awz
            wz = r02 * awx + r12 * awy + r22 * awz
            x[ROW_T_ARMED] += dt
            freeze = x[ROW_TAIL + 1] != 0.0
            x[16] = 1.0 if freeze else 0.0
            # --- InnerLoop.update ---
            vsx, vsy, vsz = x[6], x[7], x[8]
            pcx, pcy, pcz = x[3] != 0.0, x[4] != 0.0, x[5] != 0.0
            if pcx or pcy or pcz:
                if pcx:
                    vsx += P[5] * (x[0] - px)
                if pcy:
                    vsy += P[6] * (x[1] - py)
                if pcz:
                    vsz += P[7] * (x[2] - pz)
            h2 = vsx * vsx + vsy * vsy
            if h2 > v_xy_max * v_xy_max:
                s = v_xy_max / math.sqrt(h2)
                vsx *= s
                vsy *= s
            lim = x[14]
            if vsz > lim:
                vsz = lim
            else:
                lim = -x[15]
                if vsz < lim:
                    vsz = lim
            ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
            ivx, ivy, ivz = x[17], x[18], x[19]
            ax = P[8] * ex + ivx + x[9]
            ay = P[9] * ey + ivy + x[10]
            az = P[10] * ez + ivz + x[11]
            if vel_d:
                if x[26] != 0.0:
                    ax -= P[14] * (vx - x[23]) / dt
                    ay -= P[15] * (vy - x[24]) / dt
                    az -= P[16] * (vz - x[25]) / dt
                x[23], x[24], x[25], x[26] = vx, vy, vz, 1.0
            h2 = ax * ax + ay * ay
            sat_xy = h2 > amax * amax
            if sat_xy:
                s = amax / math.sqrt(h2)
                ax *= s
                ay *= s
            sat_z = True
            if az > a_up_max:
                az = a_up_max
            elif az < -a_down_max:
                az = -a_down_max
            else:
                sat_z = False
            fx, fy, fz = m * ax, m * ay, m * (az + g)
            if fz < T_min:
                fz = T_min
            elif fz > T_max:
                fz = T_max
            h2 = fx * fx + fy * fy
            h_max = fz * tan_tilt
            h_thr2 = T_max * T_max - fz * fz
            if h_thr2 < h_max * h_max:
                h_max = math.sqrt(h_thr2) if h_thr2 > 0.0 else 0.0
            tilt_sat = h2 > h_max * h_max
            if tilt_sat:
                s = h_max / math.sqrt(h2)
                fx *= s
                fy *= s
            x[32] = 1.0 if tilt_sat else 0.0
            if not freeze:
                if not (sat_xy or tilt_sat):
                    ivx += P[11] * ex * dt
                    ivx = amax if ivx > amax else (-amax if ivx < -amax else ivx)
                    ivy += P[12] * ey * dt
                    ivy = amax if ivy > amax else (-amax if ivy < -amax else ivy)
                if not sat_z:
                    ivz += P[13] * ez * dt
                    if ivz > a_up_max:
                        ivz = a_up_max
                    elif ivz < -a_down_max:
                        ivz = -a_down_max
                x[17], x[18], x[19] = ivx, ivy, ivz
            fn = math.sqrt(fx * fx + fy * fy + fz * fz)
            b3x, b3y, b3z = fx / fn, fy / fn, fz / fn
            yr = x[13]
            if yr > ymax:
                yr = ymax
            elif yr < -ymax:
                yr = -ymax
            yaw = math.atan2(r10, r00)
            e = (x[12] + yr * dt - yaw + math.pi) % two_pi - math.pi
            if e > 0.6 or e < -0.6:
                e = 0.6 if e > 0 else -0.6
                if yr != 0.0:
                    x[12] = yaw + e
            else:
                x[12] += yr * dt
            psi = yaw + e
            cy, sy = math.cos(psi), math.sin(psi)
            b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
            n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
            b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
            b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
            erx = 0.5 * ((b3x * r01 + b3y * r11 + b3z * r21) - (b2x * r02 + b2y * r12 + b2z * r22))
            ery = 0.5 * ((b1x * r02 + b1y * r12 + b1z * r22) - (b3x * r00 + b3y * r10 + b3z * r20))
            erz = 0.5 * ((b2x * r00 + b2y * r10 + b2z * r20) - (b1x * r01 + b1y * r11 + b1z * r21))
            qx = -P[17] * erx + yr * r20
            qx = rmax if qx > rmax else (-rmax if qx < -rmax else qx)
            qy = -P[18] * ery + yr * r21
            qy = rmax if qy > rmax else (-rmax if qy < -rmax else qy)
            qz = -P[19] * erz + yr * r22
            qz = ymax if qz > ymax else (-ymax if qz < -ymax else qz)
            T = fx * r02 + fy * r12 + fz * r22
            if T < 0.0:
                T = 0.0
            x[31] = T
            irx, iry, irz = x[20], x[21], x[22]
            dx, dy, dz = qx - wx, qy - wy, qz - wz
            alx = P[20] * dx + irx
            aly = P[21] * dy + iry
            alz = P[22] * dz + irz
            if rate_d:
                if x[30] != 0.0:
                    alx -= P[26] * (wx - x[27]) / dt
                    aly -= P[27] * (wy - x[28]) / dt
                    alz -= P[28] * (wz - x[29]) / dt
                x[27], x[28], x[29], x[30] = wx, wy, wz, 1.0
            if not freeze:
                irx += P[23] * dx * dt
                irx = 5.0 if irx > 5.0 else (-5.0 if irx < -5.0 else irx)
                iry += P[24] * dy * dt
                iry = 5.0 if iry > 5.0 else (-5.0 if iry < -5.0 else iry)
                irz += P[25] * dz * dt
                irz = 2.0 if irz > 2.0 else (-2.0 if irz < -2.0 else irz)
                x[20], x[21], x[22] = irx, iry, irz
            tx = Jx * alx + (Jz - Jy) * wy * wz
            ty = Jy * aly + (Jx - Jz) * wz * wx
            tz = Jz * alz + (Jy - Jx) * wx * wy
            # --- InnerLoop.mix ---
            r0 = P[43] * tx + P[47] * ty
            r1 = P[44] * tx + P[48] * ty
            r2 = P[45] * tx + P[49] * ty
            r3 = P[46] * tx + P[50] * ty
            base = T * 0.25
            y0, y1, y2, y3 = P[51] * tz, P[52] * tz, P[53] * tz, P[54] * tz
            f0, f1, f2, f3 = base + r0 + y0, base + r1 + y1, base + r2 + y2, base + r3 + y3
            if min(f0, f1, f2, f3) >= fmin and max(f0, f1, f2, f3) <= fmax:
                c0 = math.sqrt(f0 / kf) if f0 > 0.0 else 0.0
                c1 = math.sqrt(f1 / kf) if f1 > 0.0 else 0.0
                c2 = math.sqrt(f2 / kf) if f2 > 0.0 else 0.0
                c3 = math.sqrt(f3 / kf) if f3 > 0.0 else 0.0
            else:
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
                c0 = math.sqrt(max(f0 + k * y0, 0.0) / kf)
                c1 = math.sqrt(max(f1 + k * y1, 0.0) / kf)
                c2 = math.sqrt(max(f2 + k * y2, 0.0) / kf)
                c3 = math.sqrt(max(f3 + k * y3, 0.0) / kf)
        # --- Motors.step ---
        r = ROW_RPM
        w0, w1, w2, w3 = x[r], x[r + 1], x[r + 2], x[r + 3]
        c0 = 0.0 if c0 < 0.0 else (mx if c0 > mx else c0)
        c1 = 0.0 if c1 < 0.0 else (mx if c1 > mx else c1)
        c2 = 0.0 if c2 < 0.0 else (mx if c2 > mx else c2)
        c3 = 0.0 if c3 < 0.0 else (mx if c3 > mx else c3)
        w0 += (au if c0 > w0 else ad) * (c0 - w0)
        w1 += (au if c1 > w1 else ad) * (c1 - w1)
        w2 += (au if c2 > w2 else ad) * (c2 - w2)
        w3 += (au if c3 > w3 else ad) * (c3 - w3)
        x[r], x[r + 1], x[r + 2], x[r + 3] = w0, w1, w2, w3
        s0, s1, s2, s3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
        kfe = kf
        ground = x[ROW_TAIL + 2]
        if not math.isnan(ground):
            height = pz - ground
            h = height if height > ge_h_min else ge_h_min
            q = prop_radius / (4.0 * h)
            kfe = kf * (1.0 + ge_coeff * q * q)
        f0, f1, f2, f3 = kfe * s0, kfe * s1, kfe * s2, kfe * s3
        T = f0 + f1 + f2 + f3
        tx = P[63] * f0 + P[64] * f1 + P[65] * f2 + P[66] * f3
        ty = -(P[59] * f0 + P[60] * f1 + P[61] * f2 + P[62] * f3)
        tz = km * (P[67] * s0 + P[68] * s1 + P[69] * s2 + P[70] * s3)
        # --- wrench in the world frame (Vehicle._pre_step) ---
        fx, fy, fz = T * r02, T * r12, T * r22
        if drag:
            s = (w0 + w1 + w2 + w3) * rpm_to_rad
            kxy = drag_xy * s
            kz = drag_z * s
            ax, ay, az = vx - x[ROW_TAIL + 3], vy - x[ROW_TAIL + 4], vz - x[ROW_TAIL + 5]
            ux = kxy * (r00 * ax + r10 * ay + r20 * az)
            uy = kxy * (r01 * ax + r11 * ay + r21 * az)
            uz = kz * (r02 * ax + r12 * ay + r22 * az)
            fx += r00 * ux + r01 * uy + r02 * uz
            fy += r10 * ux + r11 * uy + r12 * uz
            fz += r20 * ux + r21 * uy + r22 * uz
        o = ROW_OUT
        x[o] = fx
        x[o + 1] = fy
        x[o + 2] = fz
        x[o + 3] = r00 * tx + r01 * ty + r02 * tz
        x[o + 4] = r10 * tx + r11 * ty + r12 * tz
        x[o + 5] = r20 * tx + r21 * ty + r22 * tz


def _pairs(S, limit2, OUT):
    """The pairs (a < b, in order) of the vehicles whose centres, the positions in the rows
    of ``S``, are closer than ``sqrt(limit2)``: writes a·n + b into ``OUT``, returns how many."""
    n = S.shape[0]
    k = 0
    for a in range(n):
        ax, ay, az = S[a, ROW_IN], S[a, ROW_IN + 1], S[a, ROW_IN + 2]
        for b in range(a + 1, n):
            dx, dy, dz = S[b, ROW_IN] - ax, S[b, ROW_IN + 1] - ay, S[b, ROW_IN + 2] - az
            if dx * dx + dy * dy + dz * dz < limit2:
                OUT[k] = a * n + b
                k += 1
    return k


if numba is not None:
    from numba import types as _t

    _f8 = _t.float64
    _sig = _t.void(_f8[::1], _f8[:, ::1])
    fleet_step = numba.njit(_sig, cache=True, nogil=True)(_kernel)
    _sig_pairs = _t.int64(_f8[:, ::1], _f8, _t.int64[::1])
    pair_candidates = numba.njit(_sig_pairs, cache=True, nogil=True)(_pairs)
else:  # pragma: no cover
    fleet_step = None
    pair_candidates = None
