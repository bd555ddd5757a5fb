"""The outer-loop law for k vehicles that fly one joint field (paper §IV-A4).

The k vehicles are one point x = [p_1ᵀ … p_kᵀ]ᵀ of configuration space R^{km}
(flightvf.multirobot), and the joint safe field F(x, t) ∈ R^{km} keeps x away from
the coincidence sets (pairs closer than ρ) and from the obstacles lifted to every
vehicle. Each vehicle flies its m-block of F, shaped by the same steps as the single
vehicle's law (:func:`flightvf.outer_loop.shape_setpoint`).

**The vehicle margin in configuration space.** Each vehicle lags its setpoint as
identified ((L1), one :class:`~flightvf.vehicle_model.VehicleResponse` for the team,
the worst of its airframes). A change of the joint setpoint by Δu splits into blocks
Δu_j, and vehicle j falls behind by at most d(‖Δu_j‖). Since d is convex with
d(0) = 0, d(w_j) ≤ (w_j/w)·d(w) for w_j ≤ w = ‖Δu‖, so the deficit of x is

    ‖e‖ = (Σ_j d(w_j)²)^½ ≤ d(w)/w · (Σ_j w_j²)^½ = d(w):

the single vehicle's bound (L1) holds for x with the configuration-space speed. So
(L2)–(L4) apply unchanged to x, its measured velocity ẋ = [v_1ᵀ … v_kᵀ]ᵀ and the
forbidden points of configuration space. For a pair the configuration distance is
‖p_i − p_j‖/√2 and λ = ρ/√2, so a margin δ there is √2·δ of separation between
the two centres; for a lifted obstacle the two distances are equal.
"""

from __future__ import annotations

import numpy as np

from flightvf.multirobot import JointCurve, LiftedObstacle, MultiRobotSystem
from flightvf.outer_loop import (
    LapCounter,
    LoopOutput,
    MarginGovernor,
    OuterLoopConfig,
    accel_along_flow,
    all_finite,
    shape_setpoint,
)
from flightvf.params import FieldParams
from flightvf.safe_field import safe_field
from flightvf.vehicle_model import radial_bound

__all__ = ["JointOuterLoop"]


class _Samples:
    """The obstacle samples of this tick, as the source of a LiftedObstacle."""

    def __init__(self, m: int) -> None:
        self.points = np.zeros((0, m))
        self.velocities = np.zeros((0, m))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.points, self.velocities


class JointOuterLoop:
    """The law for the k vehicles of ``curve`` (a JointCurve), ρ apart, with one joint field.

    ``config`` is the per-vehicle shaping (dimension m, clamp, altitude, geofence) and
    its ``margin`` the team's vehicle margin, evaluated in configuration space.
    """

    def __init__(
        self, curve: JointCurve, rho: float, params: FieldParams, config: OuterLoopConfig
    ) -> None:
        if curve.space.m != config.dimension:
            raise ValueError(
                f"the joint curve is {curve.space.m}-D per vehicle, config.dimension is "
                f"{config.dimension}"
            )
        self.curve = curve
        self.config = config
        self.k, self.m = curve.space.k, curve.space.m
        self._samples = _Samples(self.m)
        self.free = MultiRobotSystem(curve, rho, params)
        self.with_obstacles = MultiRobotSystem(
            curve, rho, params, obstacles=[LiftedObstacle(self._samples)]
        )
        self.space = self.free.space
        self.params = self.free.params  # λ = ρ/√2, the joint skew
        self.laps = LapCounter()
        self.governor = MarginGovernor(self.params, config.margin)

    def step(
        self,
        t: float,
        positions: np.ndarray,
        points: np.ndarray,
        velocities: np.ndarray,
        vel: np.ndarray | None = None,
        state_age: float | None = None,
        position_cov: np.ndarray | None = None,
    ) -> list[LoopOutput]:
        """One tick for every vehicle: world positions (k, 3), workspace obstacle samples
        (N, m), the vehicles' measured velocities (k, 3) if known, the age of the oldest
        state and each sample's position covariance (N, m, m) if known; one LoopOutput
        per vehicle (all with the same error if any)."""
        k, m = self.k, self.m
        positions = np.asarray(positions, dtype=float)
        space = self.space
        try:
            x = space.stack(positions[:, :m])
            xdot = None if vel is None else space.stack(np.asarray(vel, dtype=float)[:, :m])
            if len(points):
                self._samples.points, self._samples.velocities = points, velocities
                system = self.with_obstacles
            else:
                system = self.free
            O, V = system.forbidden_points(x, t)
            lifted = None
            if position_cov is not None and len(points):
                # The lifted points come last, all N of them once per vehicle j, and the
                # line of sight of a lifted point is vehicle j's own (x differs from it in
                # block j only). The pairs' sets are the vehicles' positions, known exactly.
                own = len(O) - k * len(points)
                P = positions[:, :m]
                lifted = np.concatenate(
                    [np.zeros(own)] + [radial_bound(P[j], points, position_cov) for j in range(k)]
                )
            mg, O_e, params = self.governor.tick(t, x, O, V, xdot, state_age, lifted)
            params = system.params if params is None else params
            s_prev = self.laps.s_prev
            ft = safe_field(x, t, self.curve, O_e, V, params, s_prev=s_prev, terms=True)
            F = np.asarray(ft.F, dtype=float)
            if not all_finite(F):
                raise FloatingPointError(f"joint F is not finite: {F!r}")
            accel = None
            if self.config.accel_feedforward and self.governor.feedforward_allowed(
                mg.delta, ft.Theta
            ):

                def joint(q: np.ndarray, tq: float, pts: np.ndarray) -> np.ndarray:
                    if len(pts):
                        self._samples.points = pts
                    return system.joint_field(q, tq, s_prev=s_prev)

                accel = space.unstack(
                    accel_along_flow(joint, x, t, F, points, velocities, self.config.dfdt_step)
                )
                if not all_finite(accel):
                    raise FloatingPointError(f"joint dF/dt is not finite: {accel!r}")
        except Exception as exc:  # noqa: BLE001 - any failure of the math must become a hold
            return [LoopOutput(None, error=f"{type(exc).__name__}: {exc}") for _ in range(k)]
        self.laps.update(float(np.asarray(ft.s_star)))
        Fk = space.unstack(F)
        out = []
        for i in range(k):
            a_i = None if accel is None else accel[i]
            v, a3, saturated = shape_setpoint(Fk[i], a_i, positions[i], self.config)
            out.append(
                LoopOutput(
                    v,
                    a3,
                    Fk[i],
                    ft,
                    saturated,
                    margin=mg.delta,
                    approach_speed=mg.approach_speed,
                    uncertainty=0.0 if lifted is None else float(lifted.max()),
                )  # fmt: skip
            )
        return out
