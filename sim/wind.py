"""Wind: a uniform air velocity, mean plus gusts (an Ornstein-Uhlenbeck process).

    g_{k+1} = a·g_k + σ·sqrt(1 - a²)·ξ_k,   a = e^{-dt/τ},  ξ_k ~ N(0, I)

is the exact discretisation of dg = -g/τ dt + σ·sqrt(2/τ) dW, so the gusts have
standard deviation σ per axis and correlation time τ at any step size. The
vehicles feel it through their rotor drag, which acts on the velocity relative
to the air.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Wind", "WindField"]


@dataclass(frozen=True)
class Wind:
    """Mean wind (m/s, ENU), horizontal gust standard deviation per axis (m/s), the
    vertical one (None: half the horizontal), and the gusts' correlation time (s)."""

    mean: tuple = (0.0, 0.0, 0.0)
    gust_std: float = 0.0
    gust_tau: float = 2.0
    gust_std_z: float | None = None

    def __post_init__(self) -> None:
        m = tuple(float(x) for x in self.mean)
        if len(m) != 3 or not all(math.isfinite(x) for x in m):
            raise ValueError(f"mean: need 3 finite numbers, got {self.mean!r}")
        object.__setattr__(self, "mean", m)
        if not (math.isfinite(self.gust_std) and self.gust_std >= 0.0):
            raise ValueError(f"gust_std: must be >= 0, got {self.gust_std!r}")
        if not (math.isfinite(self.gust_tau) and self.gust_tau > 0.0):
            raise ValueError(f"gust_tau: must be > 0, got {self.gust_tau!r}")
        if self.gust_std_z is None:
            object.__setattr__(self, "gust_std_z", 0.5 * float(self.gust_std))
        elif not (math.isfinite(self.gust_std_z) and self.gust_std_z >= 0.0):
            raise ValueError(f"gust_std_z: must be >= 0, got {self.gust_std_z!r}")

    @property
    def std(self) -> tuple[float, float, float]:
        return (float(self.gust_std), float(self.gust_std), float(self.gust_std_z))


class WindField:
    """The wind's state, advanced once per physics step."""

    def __init__(self, wind: Wind, dt: float, rng: np.random.Generator) -> None:
        self.wind = wind
        self.rng = rng
        self.a = math.exp(-dt / wind.gust_tau)
        k = math.sqrt(1.0 - self.a * self.a)
        sx, sy, sz = wind.std
        self.b = (sx * k, sy * k, sz * k)
        self.gusty = any(wind.std)
        # Start in the stationary distribution, so statistics hold from t = 0.
        g = rng.standard_normal(3) * np.array(wind.std) if self.gusty else np.zeros(3)
        self.gust = [float(x) for x in g]
        self.velocity = self._total()

    def _total(self) -> tuple[float, float, float]:
        mx, my, mz = self.wind.mean
        gx, gy, gz = self.gust
        return (mx + gx, my + gy, mz + gz)

    def step(self) -> tuple[float, float, float]:
        if self.gusty:
            xi = self.rng.standard_normal(3)
            a = self.a
            bx, by, bz = self.b
            gx, gy, gz = self.gust
            self.gust = [a * gx + bx * xi[0], a * gy + by * xi[1], a * gz + bz * xi[2]]
            self.velocity = self._total()
        return self.velocity
