"""Point tracks, one ``filterpy.kalman.KalmanFilter`` per tracked point id.

The state of a point in R^n is ordered by derivative, x = [p (n), v (n)] for
the constant-velocity model ([p, v, a] for constant acceleration), with
F(dt) = kron(F1, I_n), Q(dt) = kron(Q1, I_n) rebuilt for each (irregular)
time step and H = [I_n 0]. Unlike the batched cloud, the sensor noise R may be
any n × n covariance (an anisotropic stereo camera, say).

Gating is done on the prior before filterpy's update: with the predicted
x⁻, P⁻ and S = H P⁻ Hᵀ + R the squared Mahalanobis distance
d² = (z − H x⁻)ᵀ S⁻¹ (z − H x⁻) is χ²(n) for a consistent filter, and a
measurement beyond the gate is rejected without touching the track.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np
from filterpy.kalman import KalmanFilter

from .models import KinematicModel


class PointTrack:
    """One point, one filterpy KalmanFilter, started at (t, z) with unknown velocity."""

    def __init__(
        self,
        t: float,
        z: np.ndarray,
        model: KinematicModel,
        R: np.ndarray,
        sigma_v: float,
        sigma_a: float,
    ) -> None:
        n = len(z)
        self.n = n
        self.model = model
        self.R = R
        self.sigma_v, self.sigma_a = sigma_v, sigma_a
        self.kf = KalmanFilter(dim_x=model.order * n, dim_z=n)
        self.kf.H = model.H(n)
        self.kf.R = R.copy()
        self.restart(t, z)

    def restart(self, t: float, z: np.ndarray) -> None:
        n, k = self.n, self.model.order
        self.kf.x = np.zeros(k * n)
        self.kf.x[:n] = z
        P = np.zeros((k * n, k * n))
        P[:n, :n] = self.R
        P[n : 2 * n, n : 2 * n] = self.sigma_v**2 * np.eye(n)
        if k == 3:
            P[2 * n :, 2 * n :] = self.sigma_a**2 * np.eye(n)
        self.kf.P = P
        self.t = float(t)
        self.rejections = 0

    def snapshot(self) -> tuple:
        """The filter state an update changes, for :meth:`restore` (an update refused
        after the fact: the tracker's speed gate)."""
        return self.kf.x.copy(), self.kf.P.copy(), self.t, self.rejections

    def restore(self, state: tuple) -> None:
        self.kf.x, self.kf.P, self.t, self.rejections = state

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x⁻, P⁻, F, Q) at ``t`` without changing the track."""
        dt = t - self.t
        F = self.model.F(dt, self.n)
        Q = self.model.Q(max(dt, 0.0), self.n)
        return F @ self.kf.x, F @ self.kf.P @ F.T + Q, F, Q

    def mahalanobis2(self, t: float, z: np.ndarray) -> float:
        x, P, _, _ = self.predicted(t)
        H = self.kf.H
        y = z - H @ x
        S = H @ P @ H.T + self.kf.R
        return float(y @ np.linalg.solve(S, y))

    def update(self, t: float, z: np.ndarray) -> None:
        dt = t - self.t
        self.kf.predict(F=self.model.F(dt, self.n), Q=self.model.Q(dt, self.n))
        self.kf.update(z)
        self.t = float(t)
        self.rejections = 0


class PointTracks:
    """A dictionary of filterpy point tracks with the interface of ``BatchedPointTracks``."""

    def __init__(
        self,
        n: int,
        model: KinematicModel,
        R: np.ndarray,
        sigma_v: float,
        sigma_a: float,
        gate: float,
        max_rejections: int,
        max_speed: float = float("inf"),
    ) -> None:
        self.n = n
        self.model = model
        self.R = np.asarray(R, dtype=float)
        self.sigma_v, self.sigma_a = sigma_v, sigma_a
        self.gate = float(gate)
        self.max_rejections = int(max_rejections)
        self.max_speed = float(max_speed)
        self.tracks: dict[Hashable, PointTrack] = {}

    def __len__(self) -> int:
        return len(self.tracks)

    def __contains__(self, track_id: Hashable) -> bool:
        return track_id in self.tracks

    @property
    def ids(self) -> list:
        return list(self.tracks)

    def known(self, ids: Sequence[Hashable]) -> np.ndarray:
        return np.array([i in self.tracks for i in ids], dtype=bool)

    def times(self) -> np.ndarray:
        return np.array([tr.t for tr in self.tracks.values()], dtype=float)

    def oldest(self) -> float:
        """The earliest of :meth:`times` (inf without tracks)."""
        return min((tr.t for tr in self.tracks.values()), default=float("inf"))

    def last_time(self, ids: Sequence[Hashable]) -> np.ndarray:
        return np.array([self.tracks[i].t for i in ids], dtype=float)

    def initiate(self, t: float, ids: Sequence[Hashable], z: np.ndarray) -> None:
        for i, zi in zip(ids, z):
            self.tracks[i] = PointTrack(t, zi, self.model, self.R, self.sigma_v, self.sigma_a)

    def update(
        self, t: float, ids: Sequence[Hashable], z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As ``BatchedPointTracks.update``: (accepted, reinitialised, too_fast)."""
        ok = np.zeros(len(ids), dtype=bool)
        restart = np.zeros(len(ids), dtype=bool)
        too_fast = np.zeros(len(ids), dtype=bool)
        n = self.n
        for j, (i, zi) in enumerate(zip(ids, z)):
            tr = self.tracks[i]
            if tr.mahalanobis2(t, zi) <= self.gate:
                saved = tr.snapshot()
                tr.update(t, zi)
                v = tr.kf.x[n : 2 * n]
                if v @ v <= self.max_speed**2:
                    ok[j] = True
                    continue
                tr.restore(saved)
                too_fast[j] = True
            tr.rejections += 1
            if tr.rejections >= self.max_rejections:
                tr.restart(t, zi)
                restart[j] = True
        return ok, restart, too_fast

    def estimate(
        self, t: float, with_cov: bool | str = True
    ) -> tuple[list, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        n = self.n
        ids = list(self.tracks)
        M = len(ids)
        pos, vel = np.zeros((M, n)), np.zeros((M, n))
        cov, t_last = np.zeros((M, 2 * n, 2 * n)), np.zeros(M)
        for j, i in enumerate(ids):
            tr = self.tracks[i]
            x, P, _, _ = tr.predicted(t)
            pos[j], vel[j] = x[:n], x[n : 2 * n]
            cov[j] = P[: 2 * n, : 2 * n]
            t_last[j] = tr.t
        if with_cov == "position":
            return ids, pos, vel, np.ascontiguousarray(cov[:, :n, :n]), t_last
        return ids, pos, vel, cov if with_cov else None, t_last

    def remove(self, ids: Sequence[Hashable]) -> None:
        for i in ids:
            del self.tracks[i]
