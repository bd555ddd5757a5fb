"""A noisy, lossy obstacle sensor for campaign runs: what the field sees instead of the truth.

At every sensor tick (``rate`` Hz) each obstacle surface point is observed with
probability ``1 − dropout``; an observation is the true point plus Gaussian noise
(σ = ``noise`` m) and its velocity plus Gaussian noise (σ = ``velocity_noise``
m/s). Between observations a point is extrapolated at its last measured
velocity, so a dropped point goes stale instead of vanishing — dropping it
would *raise* D^h (spec §2: the smooth distance is only conservative over the
full set). The first tick observes every point (initial detection).

Deterministic: the noise comes from the run's own sensor stream and depends only
on the tick number, not on how often the integrator queries the sensor.
"""

from __future__ import annotations

import math

import numpy as np


class NoisySensor:
    """``obstacle_source(t, p) -> (points, velocities)`` for ``run_kinematic``."""

    def __init__(self, obstacles, n: int, rng: np.random.Generator, sensor: dict):
        self.obstacles = list(obstacles)
        self.n = n
        self.rng = rng
        self.noise = float(sensor["noise"])
        self.velocity_noise = float(sensor["velocity_noise"])
        self.dropout = float(sensor["dropout"])
        self.period = 1.0 / float(sensor["rate"])
        self.tick = -1
        self.pos: np.ndarray | None = None
        self.vel: np.ndarray | None = None
        self.t_meas: np.ndarray | None = None
        self.observed = 0
        self.dropped = 0

    def _truth(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.obstacles:
            return np.zeros((0, self.n)), np.zeros((0, self.n))
        pv = [o.sample(t) for o in self.obstacles]
        return np.concatenate([a for a, _ in pv]), np.concatenate([b for _, b in pv])

    def _observe(self, tick: int) -> None:
        t = tick * self.period
        pts, vel = self._truth(t)
        m = len(pts)
        if self.pos is None:
            seen = np.ones(m, dtype=bool)
            self.pos, self.vel, self.t_meas = pts.copy(), vel.copy(), np.full(m, t)
        else:
            seen = self.rng.random(m) >= self.dropout
        noise_p = self.rng.normal(scale=1.0, size=(m, self.n)) * self.noise
        noise_v = self.rng.normal(scale=1.0, size=(m, self.n)) * self.velocity_noise
        self.pos[seen] = pts[seen] + noise_p[seen]
        self.vel[seen] = vel[seen] + noise_v[seen]
        self.t_meas[seen] = t
        self.observed += int(seen.sum())
        self.dropped += int(m - seen.sum())

    def __call__(self, t: float, p=None) -> tuple[np.ndarray, np.ndarray]:
        tick = max(0, math.floor(t / self.period + 1e-9))
        if tick > self.tick:
            # Integrators query at t, t + dt/2, t + dt; ticks skipped between two queries
            # are not observed (the sensor is slower than the query rate otherwise).
            self._observe(tick)
            self.tick = tick
        age = (t - self.t_meas)[:, None]
        return self.pos + self.vel * age, self.vel.copy()
