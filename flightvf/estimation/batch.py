"""Batched point tracks: a cloud of Kalman filters that share one model, vectorised.

When every point of a cloud has the same kinematic model and an isotropic
sensor noise R = σ² I, the n-dimensional filter of each point splits into n
identical one-axis filters: F, Q and H act on each axis alike and the
covariance, hence the gain, is the same k × k matrix for every axis. So the
state of M points is stored as

    x: (M, n, k)     position and derivatives per point and axis
    P: (M, k, k)     one covariance per point, shared by its n axes

and one predict/update of the whole cloud is a handful of numpy operations on
(M, k, k) arrays. Points measured at the same instants (a depth camera frame,
a motion-capture frame) have identical P and so share one gain; points that
missed frames simply carry their own P. The math is that of
``filterpy.kalman.KalmanFilter`` (Joseph-form update), checked against it in
the tests.

Per point and axis, with prior x⁻ = F x, P⁻ = F P Fᵀ + Q:

    y = z − x⁻₀,   S = P⁻₀₀ + σ²,   K = P⁻[:, 0] / S
    x = x⁻ + K y,  P = (I − K H) P⁻ (I − K H)ᵀ + σ² K Kᵀ

and the squared Mahalanobis distance of the n-dimensional innovation is
d² = Σ_axes y² / S, χ² with n degrees of freedom: the gate.
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence

import numpy as np

from .models import KinematicModel


def _joint_cov(P1: np.ndarray, n: int) -> np.ndarray:
    """(M, k, k) per-axis covariances -> (M, 2n, 2n) of [position, velocity]."""
    M = P1.shape[0]
    out = np.zeros((M, 2, n, 2, n))
    for i in range(n):
        out[:, :, i, :, i] = P1[:, :2, :2]
    return out.reshape(M, 2 * n, 2 * n)


class BatchedPointTracks:
    """Vectorised point tracks keyed by id, one shared model, isotropic noise ``sigma``.

    The tracker (``ObstacleTracker``) checks timestamps and finiteness before
    calling ``update``; this class does the filtering, the gate and the
    re-initialisation of a track whose measurements keep failing the gate.
    """

    def __init__(
        self,
        n: int,
        model: KinematicModel,
        sigma: float,
        sigma_v: float,
        sigma_a: float,
        gate: float,
        max_rejections: int,
    ) -> None:
        self.n = n
        self.model = model
        self.r = float(sigma) ** 2
        self.P0 = model.initial_P1(sigma, sigma_v, sigma_a)
        self.gate = float(gate)
        self.max_rejections = int(max_rejections)
        k = model.order
        self.ids: list[Hashable] = []
        self._row: dict[Hashable, int] = {}
        self.x = np.zeros((0, n, k))
        self.P = np.zeros((0, k, k))
        self.t = np.zeros(0)
        self.rejections = np.zeros(0, dtype=int)
        # A cloud is usually measured with the same id list every frame: cache its rows.
        self._cache_ids: list | None = None
        self._cache_rows = np.zeros(0, dtype=np.intp)
        self._cache_dt: float | None = None
        self._cache_FQ: tuple[np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, track_id: Hashable) -> bool:
        return track_id in self._row

    def lookup(self, ids: Sequence[Hashable]) -> np.ndarray:
        """Row of each id, -1 for ids without a track."""
        if self._cache_ids is not None and ids == self._cache_ids:
            return self._cache_rows
        get = self._row.get
        rows = np.fromiter((get(i, -1) for i in ids), dtype=np.intp, count=len(ids))
        self._cache_ids, self._cache_rows = list(ids), rows
        return rows

    def rows(self, ids: Sequence[Hashable]) -> np.ndarray:
        rows = self.lookup(ids)
        if rows.size and rows.min() < 0:
            raise KeyError("no track for some ids")
        return rows

    def known(self, ids: Sequence[Hashable]) -> np.ndarray:
        return self.lookup(ids) >= 0

    def times(self) -> np.ndarray:
        """Time of the last accepted measurement of every track, in ``ids`` order."""
        return self.t

    def last_time(self, ids: Sequence[Hashable]) -> np.ndarray:
        """Time of the last accepted measurement (= time of the stored state)."""
        return self.t[self.rows(ids)]

    def initiate(self, t: float, ids: Sequence[Hashable], z: np.ndarray) -> None:
        """New tracks at the measured positions, velocity unknown (large covariance)."""
        M = len(ids)
        if M == 0:
            return
        x = np.zeros((M, self.n, self.model.order))
        x[:, :, 0] = z
        self._cache_ids = None
        base = len(self.ids)
        for j, i in enumerate(ids):
            self._row[i] = base + j
        self.ids.extend(ids)
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, np.broadcast_to(self.P0, (M,) + self.P0.shape)])
        self.t = np.concatenate([self.t, np.full(M, float(t))])
        self.rejections = np.concatenate([self.rejections, np.zeros(M, dtype=int)])

    def _predict(self, rows: np.ndarray | slice, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if dt.size and np.all(dt == dt.flat[0]):
            dt0 = float(dt.flat[0])
            if dt0 != self._cache_dt:
                F = self.model.F1(dt0)
                Q = self.model.Q1(max(dt0, 0.0))  # no process noise backwards in time
                self._cache_dt, self._cache_FQ = dt0, (F, Q)
            F, Q = self._cache_FQ
            xp = self.x[rows] @ F.T
            Pp = F @ self.P[rows] @ F.T + Q
        else:
            F = self.model.F1_batch(dt)
            Q = self.model.Q1_batch(np.maximum(dt, 0.0))
            xp = np.einsum("mij,maj->mai", F, self.x[rows])
            Pp = F @ self.P[rows] @ np.swapaxes(F, 1, 2) + Q
        return xp, Pp

    def update(
        self, t: float, ids: Sequence[Hashable], z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One measurement per id at time ``t`` (later than each track's state).

        Returns (accepted, reinitialised) boolean masks over ``ids``; a gated
        measurement leaves its track untouched unless it is the
        ``max_rejections``-th in a row, which restarts the track there.
        """
        rows = self.rows(ids)
        dt = t - self.t[rows]
        xp, Pp = self._predict(rows, dt)
        y = z - xp[:, :, 0]
        S = Pp[:, 0, 0] + self.r
        d2 = np.einsum("ma,ma->m", y, y) / S
        ok = d2 <= self.gate

        K = Pp[:, :, 0] / S[:, None]
        k = self.model.order
        A = np.broadcast_to(np.eye(k), Pp.shape).copy()
        A[:, :, 0] -= K
        P_new = A @ Pp @ np.swapaxes(A, 1, 2) + self.r * K[:, :, None] * K[:, None, :]
        x_new = xp + y[:, :, None] * K[:, None, :]

        acc = rows[ok]
        self.x[acc] = x_new[ok]
        self.P[acc] = P_new[ok]
        self.t[acc] = t
        self.rejections[acc] = 0

        bad = rows[~ok]
        self.rejections[bad] += 1
        restart = np.zeros(len(rows), dtype=bool)
        restart[~ok] = self.rejections[bad] >= self.max_rejections
        if restart.any():
            r = rows[restart]
            self.x[r] = 0.0
            self.x[r, :, 0] = z[restart]
            self.P[r] = self.P0
            self.t[r] = t
            self.rejections[r] = 0
        return ok, restart

    def estimate(
        self, t: float, with_cov: bool = True
    ) -> tuple[list, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """All tracks extrapolated to ``t`` (state unchanged).

        Returns (ids, positions (M, n), velocities (M, n), cov (M, 2n, 2n) of
        [position, velocity], time of last accepted measurement (M,)).
        """
        if not self.ids:
            n = self.n
            return [], np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, 2 * n, 2 * n)), self.t
        dt = t - self.t
        xp, Pp = self._predict(slice(None), dt)
        cov = _joint_cov(Pp, self.n) if with_cov else None
        return list(self.ids), xp[:, :, 0], xp[:, :, 1], cov, self.t.copy()

    def remove(self, ids: Sequence[Hashable]) -> None:
        if not ids:
            return
        keep = np.ones(len(self.ids), dtype=bool)
        keep[self.rows(ids)] = False
        self._cache_ids = None
        self.ids = [i for i, k in zip(self.ids, keep) if k]
        self._row = {i: j for j, i in enumerate(self.ids)}
        self.x, self.P = self.x[keep], self.P[keep]
        self.t, self.rejections = self.t[keep], self.rejections[keep]
