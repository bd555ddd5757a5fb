"""Rigid-body tracks from pose measurements: linear and angular velocity, surface velocities.

A motion-capture system reports the pose of a body: the position c of its
origin and its orientation R (body -> world). A body point with body
coordinates r is at o = c + R r and moves with

    ȯ = v + ω × (R r)                        (ω in the world frame)

so a translation-only model misses the ω × (R r) term: for the paper's 2-D
square rotating at 1 rad/s it is up to 0.57 m/s at the corners.

The track has two independent filters:

- translation: a ``PointTrack`` (filterpy KalmanFilter, CV or CA) on c;
- rotation: an error-state Kalman filter on SO(n) with a constant world-frame
  angular velocity. The nominal state is (R̂, ω̂); the error state
  e = [δθ, δω] (2d entries, d = 1 in 2-D, 3 in 3-D) is defined by
  R = Exp(δθ) R̂, ω = ω̂ + δω. Over dt

      R̂⁻ = Exp(ω̂ dt) R̂,   ω̂⁻ = ω̂,
      F = [[Ad(Exp(ω̂ dt)), J_l(ω̂ dt) dt], [0, I]],   P⁻ = F P Fᵀ + Q

  with Q the continuous white-noise model (white angular acceleration of
  spectral density q_ω, rad²/s³: ``filterpy.common.Q_continuous_white_noise``
  per tangent axis, ordered [δθ, δω]).
  A measured R_m = Exp(ν) R, ν ~ N(0, σ_θ² I), gives the residual
  y = Log(R_m R̂⁻ᵀ) ≈ δθ + ν: H = [I 0], the usual update, then the correction
  δθ is moved into R̂ = Exp(δθ) R̂⁻ and reset to zero.

Surface points and their covariance follow by linearisation: with a = R̂ r,
∂o/∂δθ = L(a) and ∂ȯ/∂δθ = W(ω̂) L(a), ∂ȯ/∂δω = L(a) (``rotations.lever``).
"""

from __future__ import annotations

import numpy as np

from . import rotations as so
from .models import KinematicModel
from .point_tracks import PointTrack


class RotationTrack:
    """Error-state Kalman filter of (R, ω) on SO(n), n = 2 or 3."""

    def __init__(
        self, t: float, R: np.ndarray, q_omega: float, sigma_theta: float, sigma_omega: float
    ) -> None:
        self.n = R.shape[0]
        self.d = so.tangent_dim(self.n)
        self.q_omega = float(q_omega)
        self._model = KinematicModel(2, self.q_omega)  # CV on each tangent axis
        self.Rm = sigma_theta**2 * np.eye(self.d)
        self.sigma_theta, self.sigma_omega = sigma_theta, sigma_omega
        self.restart(t, R)

    def restart(self, t: float, R: np.ndarray) -> None:
        d = self.d
        self.R = np.array(R, dtype=float)
        self.omega = np.zeros(d)
        self.P = np.diag([self.sigma_theta**2] * d + [self.sigma_omega**2] * d)
        self.t = float(t)
        self._memo: tuple | None = None

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R̂⁻, ω̂⁻, P⁻) at ``t`` without changing the track."""
        # A pose is gated (innovation) and then taken (update) at the same t on the same
        # state: the second prediction is the first (state arrays are replaced, never
        # written in place, so identity says the state is unchanged).
        memo = self._memo
        if memo is not None and memo[0] == t and memo[1] is self.R and memo[2] is self.omega \
                and memo[3] is self.P and memo[4] == self.t:  # fmt: skip
            R_pred, omega, P = memo[5]
            return R_pred.copy(), omega.copy(), P.copy()
        out = self._predict(t)
        self._memo = (t, self.R, self.omega, self.P, self.t, out)
        return out[0].copy(), out[1].copy(), out[2].copy()

    def _predict(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.d
        dt = t - self.t
        phi = self.omega * dt
        E = so.exp_map(phi)
        F = np.eye(2 * d)
        F[:d, :d] = so.adjoint(E)
        F[:d, d:] = so.left_jacobian(phi) * dt
        Q = self._model.Q(max(dt, 0.0), d)
        return E @ self.R, self.omega.copy(), F @ self.P @ F.T + Q

    def innovation(self, t: float, R_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual y = Log(R_m R̂⁻ᵀ) and its covariance S."""
        R_pred, _, P = self.predicted(t)
        y = so.log_map(R_meas @ R_pred.T)
        return y, P[: self.d, : self.d] + self.Rm

    def update(self, t: float, R_meas: np.ndarray) -> None:
        d = self.d
        R_pred, omega, P = self.predicted(t)
        y = so.log_map(R_meas @ R_pred.T)
        S = P[:d, :d] + self.Rm
        K = np.linalg.solve(S, P[:d, :]).T  # P Hᵀ S⁻¹ (S symmetric)
        e = K @ y
        IKH = np.eye(2 * d)
        IKH[:, :d] -= K
        self.P = IKH @ P @ IKH.T + K @ self.Rm @ K.T
        self.R = so.exp_map(e[:d]) @ R_pred
        self.omega = omega + e[d:]
        self.t = float(t)


class RigidBodyTrack:
    """A body's pose track and its sampled surface points ``body_points`` (N, n)."""

    def __init__(
        self,
        t: float,
        position: np.ndarray,
        R: np.ndarray,
        body_points: np.ndarray,
        model: KinematicModel,
        sigma_p: float,
        sigma_v: float,
        sigma_a: float,
        q_omega: float,
        sigma_theta: float,
        sigma_omega: float,
    ) -> None:
        n = len(position)
        self.n = n
        self.body_points = body_points
        self.translation = PointTrack(t, position, model, sigma_p**2 * np.eye(n), sigma_v, sigma_a)
        self.rotation = RotationTrack(t, R, q_omega, sigma_theta, sigma_omega)
        self.rejections = 0

    @property
    def body_points(self) -> np.ndarray:
        return self._body_points

    @body_points.setter
    def body_points(self, pts: np.ndarray) -> None:
        self._body_points = np.asarray(pts, dtype=float).reshape(-1, self.n)

    @property
    def t(self) -> float:
        return self.translation.t

    @property
    def dof(self) -> int:
        """Degrees of freedom of the pose innovation (for the χ² gate)."""
        return self.n + self.rotation.d

    def restart(self, t: float, position: np.ndarray, R: np.ndarray) -> None:
        self.translation.restart(t, position)
        self.rotation.restart(t, R)
        self.rejections = 0

    def snapshot(self) -> tuple:
        """The filter state an update changes, for :meth:`restore` (an update refused
        after the fact: the tracker's speed gate)."""
        rot = self.rotation
        rotation = (rot.R.copy(), rot.omega.copy(), rot.P.copy(), rot.t)
        return self.translation.snapshot(), rotation, self.rejections

    def restore(self, state: tuple) -> None:
        translation, rotation, self.rejections = state
        self.translation.restore(translation)
        rot = self.rotation
        rot.R, rot.omega, rot.P, rot.t = rotation

    def max_point_speed2(self) -> float:
        """The largest squared speed ‖v + ω × (R r)‖² of a surface point at the track's
        own time: :meth:`estimate`'s velocities at ``self.t`` without extrapolating the
        state by zero seconds (the tracker's speed gate, after every pose)."""
        n = self.n
        rot = self.rotation
        v = self.translation.kf.x[n : 2 * n]
        vel = v + so.omega_cross(rot.omega, self.body_points @ rot.R.T)
        return float(np.einsum("ma,ma->m", vel, vel).max())

    def mahalanobis2(self, t: float, position: np.ndarray, R: np.ndarray) -> float:
        y, S = self.rotation.innovation(t, R)
        return self.translation.mahalanobis2(t, position) + float(y @ np.linalg.solve(S, y))

    def update(self, t: float, position: np.ndarray, R: np.ndarray) -> None:
        self.translation.update(t, position)
        self.rotation.update(t, R)
        self.rejections = 0

    def state(self, t: float) -> dict:
        """Pose and twist extrapolated to ``t``: c, v, R, ω (world frame)."""
        x, _, _, _ = self.translation.predicted(t)
        R, omega, _ = self.rotation.predicted(t)
        n = self.n
        return {"position": x[:n], "velocity": x[n : 2 * n], "R": R, "omega": omega}

    def estimate(
        self, t: float, with_cov: bool | str = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Surface points (N, n), their velocities v + ω × (R r) (N, n), and the
        linearised covariance of [point, velocity] (N, 2n, 2n) at ``t`` (None
        unless ``with_cov``; ``"position"``: its position block (N, n, n) only)."""
        n = self.n
        x, Pc, _, _ = self.translation.predicted(t)
        R, omega, Pr = self.rotation.predicted(t)
        d = self.rotation.d
        c, v = x[:n], x[n : 2 * n]
        a = self.body_points @ R.T
        points = c + a
        velocities = v + so.omega_cross(omega, a)
        if not with_cov:
            return points, velocities, None

        L = so.lever(a)  # (M, n, d)
        if with_cov == "position":
            # The point rows of J below are [I, 0, L, 0] and Σ is block diagonal
            # (translation, rotation): J Σ Jᵀ's point block is Pc_pp + L Pr_θθ Lᵀ,
            # without the (M, 2n, 2n + 2d) products (~0.15 ms for a 386-point body).
            cov = L @ Pr[:d, :d] @ np.swapaxes(L, 1, 2)
            cov += Pc[:n, :n]
            return points, velocities, cov
        M = len(a)
        W = so.omega_matrix(omega)
        J = np.zeros((M, 2 * n, 2 * n + 2 * d))
        J[:, :, : 2 * n] = np.eye(2 * n)
        J[:, :n, 2 * n : 2 * n + d] = L
        J[:, n:, 2 * n : 2 * n + d] = W @ L
        J[:, n:, 2 * n + d :] = L
        Sigma = np.zeros((2 * n + 2 * d, 2 * n + 2 * d))
        Sigma[: 2 * n, : 2 * n] = Pc[: 2 * n, : 2 * n]
        Sigma[2 * n :, 2 * n :] = Pr
        cov = J @ Sigma @ np.swapaxes(J, 1, 2)
        return points, velocities, cov
