"""Rotors: first-order speed lag, thrust kf·ω², yaw torque km·ω², saturation.

    dω_i/dt = (ω_cmd,i - ω_i) / τ      (τ_up when speeding up, τ_down when slowing)
    f_i = kf·ω_i² · (1 + g_e·(r_p / 4h)²)   (the bracket only with ground effect)
    T = Σ f_i,  τ_x = Σ y_i f_i,  τ_y = -Σ x_i f_i,  τ_z = Σ d_i km ω_i²

The lag is integrated exactly for a constant command over one step
(ω += (1 - e^{-dt/τ})(ω_cmd - ω)), so it is stable for any step size.
Plain floats: four rotors do not pay for numpy.
"""

from __future__ import annotations

import math

import numpy as np

from sim.airframes import Airframe

__all__ = ["Motors", "RPM_TO_RAD"]

RPM_TO_RAD = 2.0 * math.pi / 60.0
# Below this height the ground-effect formula is clipped (it diverges at h -> 0).
_GROUND_EFFECT_MIN_H = 0.25


class Motors:
    """Four rotor speeds (RPM) and the body-frame wrench they produce.

    The speeds are stored in ``rpm_store`` (4 floats; by default private, in a world a
    row of the fleet's array, see `sim.fleet`); ``rpm`` reads and writes them as a list.
    """

    def __init__(self, airframe: Airframe, dt: float, rpm_store: np.ndarray | None = None) -> None:
        self._rpm = np.zeros(4) if rpm_store is None else rpm_store
        self.airframe = airframe
        self.kf = airframe.kf
        self.km = airframe.km
        self.max_rpm = airframe.max_rpm
        self.alpha_up = 1.0 - math.exp(-dt / airframe.motor_tau_up)
        self.alpha_down = 1.0 - math.exp(-dt / airframe.motor_tau_down)
        (self.x0, self.y0), (self.x1, self.y1), (self.x2, self.y2), (self.x3, self.y3) = (
            airframe.motor_xy
        )
        self.d0, self.d1, self.d2, self.d3 = airframe.motor_dir
        self.ge_coeff = airframe.ground_effect_coeff
        self.ge_h_min = _GROUND_EFFECT_MIN_H * airframe.prop_radius
        self.prop_radius = airframe.prop_radius
        self.rpm = [0.0, 0.0, 0.0, 0.0]

    @property
    def rpm(self) -> list[float]:
        return self._rpm.tolist()

    @rpm.setter
    def rpm(self, value) -> None:
        self._rpm[:] = value

    def reset(self, rpm: float = 0.0) -> None:
        self.rpm = [rpm, rpm, rpm, rpm]

    def step(
        self, c0: float, c1: float, c2: float, c3: float, height: float | None = None
    ) -> tuple[float, float, float, float]:
        """Advance the rotor speeds toward commands c_i (RPM); return (T, τx, τy, τz), body."""
        mx = self.max_rpm
        au = self.alpha_up
        ad = self.alpha_down
        w0, w1, w2, w3 = self.rpm
        # Saturation: a command outside [0, max_rpm] is clipped by the ESC.
        c0 = 0.0 if c0 < 0.0 else (mx if c0 > mx else c0)
        c1 = 0.0 if c1 < 0.0 else (mx if c1 > mx else c1)
        c2 = 0.0 if c2 < 0.0 else (mx if c2 > mx else c2)
        c3 = 0.0 if c3 < 0.0 else (mx if c3 > mx else c3)
        w0 += (au if c0 > w0 else ad) * (c0 - w0)
        w1 += (au if c1 > w1 else ad) * (c1 - w1)
        w2 += (au if c2 > w2 else ad) * (c2 - w2)
        w3 += (au if c3 > w3 else ad) * (c3 - w3)
        self.rpm = [w0, w1, w2, w3]
        s0, s1, s2, s3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
        kf = self.kf
        if height is not None:
            h = height if height > self.ge_h_min else self.ge_h_min
            q = self.prop_radius / (4.0 * h)
            kf = kf * (1.0 + self.ge_coeff * q * q)
        f0, f1, f2, f3 = kf * s0, kf * s1, kf * s2, kf * s3
        T = f0 + f1 + f2 + f3
        tx = self.y0 * f0 + self.y1 * f1 + self.y2 * f2 + self.y3 * f3
        ty = -(self.x0 * f0 + self.x1 * f1 + self.x2 * f2 + self.x3 * f3)
        tz = self.km * (self.d0 * s0 + self.d1 * s1 + self.d2 * s2 + self.d3 * s3)
        return T, tx, ty, tz

    @property
    def rpm_sum_rad(self) -> float:
        """Σ ω_i in rad/s (rotor drag is proportional to it)."""
        w = self.rpm
        return (w[0] + w[1] + w[2] + w[3]) * RPM_TO_RAD
