"""The outer-loop law: the field F(p, t) turned into the velocity setpoint a vehicle flies.

This is the one place the law is written; the commander (``bridge``), the
in-process quadrotor runner (``flightlab.fly``) and the campaign's quadrotor mode
all call :class:`OuterLoop`, so a campaign measures what the commander flies.

Per tick, for a vehicle at world position p (3,) (z up) with obstacle samples
o_i(t), ȯ_i(t):

1. F = F(p_{1..n}, t) from the method (safe field (32) or the baseline);
2. the acceleration feed-forward a_ff = dF/dt *along the flow*,
   d/dτ F(p + τF, t + τ) with the obstacles moving on, by a forward difference of
   step ``dfdt_step`` (what PX4 offboard accepts beside a velocity setpoint:
   without it the velocity loop lags a turning setpoint);
3. lift to 3-D: a 2-D field is flown at ``altitude``, the vertical component a
   P loop v_z = k_z (z_ref − z), bounded by ±max_speed/2;
4. clamp ‖v‖ ≤ ``max_speed`` (the vehicle's limit; the field never asks for
   more than v_r unless Assumption 3 fails or near a moving curve's centre,
   where Φ_T grows without bound — the clamp is what the vehicle is sent and
   ``saturated`` says so);
5. geofence: at a wall of the box, the velocity and acceleration components
   that push out are zeroed;
6. lap counting from the unwrapped witness parameter s*, which is also the
   warm start of the next tick's witness search.

Before step 1, with a :class:`~flightvf.vehicle_model.MarginPolicy` (``margin``),
the field is evaluated for the clearance λ + δ that the vehicle's lag needs
(flightvf.vehicle_model, (L1)–(L3)); δ and the approach speed w it came from are
in the output, every tick. λ itself stays the user's.

Anything non-finite is an error (``LoopOutput.error``), never a setpoint.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flightvf import field_kernel, tick_kernel
from flightvf.curves import Curve
from flightvf.field_terms import FieldTerms
from flightvf.margin_kernel import peak_speed
from flightvf.params import FieldParams
from flightvf.safe_field import safe_field, terms_from_kernel
from flightvf.vehicle_model import (
    NO_MARGIN,
    Margin,
    MarginPolicy,
    _blend_radii,
    _positive,
    blend_width,
    displaced_points,
    inflated_params,
    margin_coefficients,
    radial_bound,
    required_margin,
    safety_margin,
)

__all__ = [
    "OuterLoopConfig",
    "LoopOutput",
    "LapCounter",
    "OuterLoop",
    "MarginGovernor",
    "lift",
    "shape_setpoint",
    "clamp_norm",
    "geofence",
    "accel_along_flow",
]

ALTITUDE_GAIN = 1.5  # 1/s: altitude hold of a 2-D field, about a 0.7 s time constant
DFDT_STEP = 0.02  # s: forward-difference step of dF/dt along the flow


@dataclass(frozen=True)
class OuterLoopConfig:
    """What shapes F into a setpoint; validated here, once.

    ``max_speed`` is the setpoint clamp (m/s); ``altitude`` the flight height of a
    2-D field; ``geofence`` a world box ``(lo (3,), hi (3,))`` or None.
    """

    dimension: int
    max_speed: float
    altitude: float = 1.0
    altitude_gain: float = ALTITUDE_GAIN
    accel_feedforward: bool = True
    dfdt_step: float = DFDT_STEP
    geofence: tuple[np.ndarray, np.ndarray] | None = None
    margin: MarginPolicy | None = None

    def __post_init__(self) -> None:
        if self.dimension not in (2, 3):
            raise ValueError(f"dimension: 2 or 3, got {self.dimension!r}")
        for name in ("max_speed", "altitude_gain", "dfdt_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
        if not math.isfinite(self.altitude):
            raise ValueError(f"altitude: must be finite, got {self.altitude!r}")
        if self.geofence is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in self.geofence)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
                raise ValueError("geofence: (lo, hi) 3-vectors with hi > lo in every axis")
            object.__setattr__(self, "geofence", (lo, hi))


@dataclass
class LoopOutput:
    """One tick: the setpoint (3,) world frame, finite, or ``error``."""

    velocity: np.ndarray | None
    accel: np.ndarray | None = None
    F: np.ndarray | None = None  # the field itself (n,)
    terms: FieldTerms | None = None
    saturated: bool = False  # the field asked for more than max_speed
    error: str | None = None
    margin: float = 0.0  # δ (L3), m: the clearance flown is λ + δ
    approach_speed: float = 0.0  # w (L2), m/s, the δ was sized for
    obstacle_speed: float = 0.0  # m/s, the fastest obstacle point seen this tick
    outside_envelope: bool = False  # that speed is one the vehicle cannot be made safe from
    uncertainty: float = 0.0  # m, the largest 3σ distance error of an obstacle point


class LapCounter:
    """Laps along the curve from the witness parameter s* (unwrapped); ``s_prev``, the last
    finite s*, is also the warm start of the witness search."""

    def __init__(self) -> None:
        self.s_prev: float | None = None
        self.travel = 0.0

    def update(self, s: float) -> float:
        if self.s_prev is not None and math.isfinite(s):
            self.travel += (s - self.s_prev + math.pi) % (2 * math.pi) - math.pi
        if math.isfinite(s):
            self.s_prev = s
        return self.count

    @property
    def count(self) -> float:
        return abs(self.travel) / (2 * math.pi)


def _scale_to(norm: float, limit: float) -> float:
    """The factor that brings a vector of length ``norm`` down to ``limit`` (1 if shorter)."""
    return limit / norm if norm > limit > 0.0 else 1.0


def clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` scaled down to norm ``limit`` if longer."""
    s = _scale_to(math.sqrt(float(v @ v)), limit)
    return v * s if s != 1.0 else v


def lift(F: np.ndarray, pos: np.ndarray, config: OuterLoopConfig) -> tuple[np.ndarray, bool]:
    """Steps 3–4: the n-D field as a clamped 3-D velocity; (v (3,), saturated).

    In plain floats, one array made at the end: on the tick after an observation frame,
    with the caches cold, each small numpy call (zeros, a 3-vector dot, a scaling) cost
    10-50 µs (measured), the arithmetic nothing."""
    n = config.dimension
    v = F.tolist() if type(F) is np.ndarray else [float(x) for x in F]
    if n == 2:
        vz = config.altitude_gain * (config.altitude - float(pos[2]))
        half = 0.5 * config.max_speed
        v.append(min(max(vz, -half), half))
    x, y, z = v
    norm = math.sqrt(x * x + y * y + z * z)
    s = _scale_to(norm, config.max_speed)
    return np.array([x * s, y * s, z * s] if s != 1.0 else v), norm > config.max_speed


def geofence(
    pos: np.ndarray, v: np.ndarray, fence, axes: int = 3, a: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Step 5 on the first ``axes`` axes: at a wall of ``fence`` = (lo, hi), the velocity
    component (and the acceleration's, in place) pushing out is zeroed; ``v`` is copied."""
    if fence is None:
        return v, a
    lo, hi = fence
    v = v.copy()
    for j in range(axes):
        if (pos[j] >= hi[j] and v[j] > 0) or (pos[j] <= lo[j] and v[j] < 0):
            v[j] = 0.0
            if a is not None:
                a[j] = 0.0
    return v, a


def accel_along_flow(
    field: Callable[[np.ndarray, float, np.ndarray], np.ndarray],
    p: np.ndarray,
    t: float,
    F: np.ndarray,
    points: np.ndarray,
    velocities: np.ndarray,
    h: float = DFDT_STEP,
) -> np.ndarray:
    """Step 2: dF/dt along ṗ = F, (F(p + hF, t + h; o + hȯ) − F) / h.

    ``field(p, t, points)`` evaluates F with the obstacle points given.
    """
    moved = points + h * velocities if len(points) else points
    return (np.asarray(field(p + h * F, t + h, moved), dtype=float) - F) / h


def shape_setpoint(
    F: np.ndarray, accel: np.ndarray | None, pos: np.ndarray, config: OuterLoopConfig
) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """Steps 3–5 for one vehicle: the n-D field and its dF/dt as the clamped, fenced 3-D
    velocity and acceleration setpoints; (v (3,), a (3,) or None, saturated)."""
    v, saturated = lift(F, pos, config)
    a3 = None
    if accel is not None:
        a = accel.tolist() if type(accel) is np.ndarray else [float(x) for x in accel]
        a3 = np.array(a + [0.0] * (3 - config.dimension))
    v, a3 = geofence(pos, v, config.geofence, 3, a3)
    return v, a3, saturated


def _peak_speed(velocities: np.ndarray, *, compiled: bool = True) -> float:
    """max_i ‖ȯ_i‖, 0 without points; ``compiled=False``: the numpy reference."""
    if not len(velocities):
        return 0.0
    if compiled:
        return peak_speed(velocities)
    return float(np.sqrt(np.einsum("ij,ij->i", velocities, velocities)).max())


def _largest(values: np.ndarray | None) -> float:
    return 0.0 if values is None or not len(values) else float(np.max(values))


def all_finite(*arrays) -> bool:
    """No NaN or inf in any of ``arrays`` (None counts as finite)."""
    for a in arrays:
        if a is None:
            continue
        if type(a) is np.ndarray and a.dtype == np.float64 and a.size <= 16:
            # a setpoint-sized vector: plain floats, without two numpy calls per check
            if not all(map(math.isfinite, a.ravel().tolist())):
                return False
        elif not np.all(np.isfinite(a)):
            return False
    return True


class MarginGovernor:
    """The vehicle margin of one outer loop, tick after tick (flightvf.vehicle_model).

    It keeps what the margin needs across ticks: the time of the last tick (a tick
    that comes late holds its setpoint longer, and (L3) charges for it), the held δ
    (δ falls no faster than the vehicle sheds approach speed) and, for the "worst"
    policy, the worst approach speed seen. The single vehicle's loop and the joint
    loop of several vehicles use it alike; for the joint loop p, the points and the
    velocities are configuration-space vectors.
    """

    def __init__(self, params: FieldParams, policy: MarginPolicy | None) -> None:
        self.params = params
        self.policy = policy
        self._w_worst = 0.0
        self._hold: tuple[float, float, float, float] | None = None  # (t, δ, w, width)
        self._t_last: float | None = None
        # (params, policy, the six coefficients that depend on nothing else)
        self._fixed_coefficients: tuple | None = None
        self._tick_constants: tuple | None = None  # (params, policy, tick_constants())

    @property
    def active(self) -> bool:
        return self.policy is not None and self.policy.mode != "none"

    def margin(
        self,
        p: np.ndarray,
        points: np.ndarray,
        velocities: np.ndarray,
        vel: np.ndarray | None,
        policy: MarginPolicy | None = None,
        uncertainty: np.ndarray | None = None,
    ) -> Margin:
        """The margin at p for this instant ((L2), (L3)); none without a policy.
        ``policy`` replaces the configured one (measured delays); ``uncertainty`` (N,)
        bounds each point's position error (m)."""
        policy = self.policy if policy is None else policy
        if policy is None or policy.mode == "none" or len(points) == 0:
            return NO_MARGIN
        if policy.mode == "worst":
            # The worst case so far: a constant margin once the fastest obstacle was seen.
            v_o = _peak_speed(velocities)
            self._w_worst = max(self._w_worst, self.params.v_r + v_o)
            w = self._w_worst
            extra = 0.0 if uncertainty is None or not len(uncertainty) else float(max(uncertainty))
            width = float(blend_width(w, self.params, policy.response))
            return Margin(safety_margin(w, policy) + max(extra, 0.0), w, width)
        if vel is None:
            raise ValueError("margin mode 'approach' needs the vehicle's velocity")
        v = np.asarray(vel, dtype=float)[: len(p)]
        if uncertainty is not None and len(uncertainty) != len(points):
            raise ValueError(
                f"uncertainty: one per obstacle point ({len(points)}), got {len(uncertainty)}"
            )
        return required_margin(p, points, velocities, v, self.params, policy, uncertainty)

    def measured_policy(self, t: float, state_age: float | None) -> MarginPolicy | None:
        """The policy with the delays of this tick: T is at least the time since the last
        tick and t_s at least the measured age of the state. A commander that falls behind
        (missed ticks, a slow link) holds a setpoint longer and flies an older state, and
        (L3) charges w for every second of it."""
        policy = self.policy
        if policy is None:
            return None
        period, age = self._delays(t, state_age)
        if period == policy.period and age == policy.state_age:
            return policy
        return policy.with_delays(period, age)

    def _delays(self, t: float, state_age: float | None) -> tuple[float, float]:
        """(T, t_s) of this tick for :meth:`measured_policy`, whose clock it advances."""
        policy = self.policy
        period, age = policy.period, policy.state_age
        if self._t_last is not None and t > self._t_last:
            period = max(period, t - self._t_last)
        if state_age is not None and math.isfinite(state_age):
            age = max(age, float(state_age))
        self._t_last = t
        return period, age

    def tick_constants(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """For the compiled tick, memoised per params and policy: the constants of
        :meth:`held`'s rates (a_e, τ_e + T + t_s of the configured policy, 2 v_r; zeros
        without a policy) and (λ, r_in, r_in0) of the uninflated parameters."""
        memo = self._tick_constants
        if memo is None or memo[0] is not self.params or memo[1] is not self.policy:
            policy = self.policy
            rates = (0.0, 0.0, 0.0)
            if policy is not None:
                resp = policy.response
                lag = resp.lag + policy.period + policy.state_age
                rates = (resp.accel, lag, 2.0 * self.params.v_r)
            radii = (self.params.lam, *_blend_radii(self.params))
            memo = self._tick_constants = (self.params, policy, (rates, radii))
        return memo[2]

    def measured_coefficients(
        self, t: float, state_age: float | None
    ) -> tuple[float, float, float, float, float, float, float]:
        """``margin_coefficients(params, measured_policy(t, state_age))`` (an active
        policy), without the policy copy (measured T differs from the configured one on
        most ticks): of the seven only τ_e + T + t_s changes from tick to tick."""
        policy = self.policy
        period, age = self._delays(t, state_age)
        if period != policy.period:
            period = _positive("period", period, zero_ok=True)  # as with_delays validates
        if age != policy.state_age:
            age = _positive("state_age", age, zero_ok=True)
        memo = self._fixed_coefficients
        if memo is None or memo[0] is not self.params or memo[1] is not policy:
            memo = (self.params, policy, margin_coefficients(self.params, policy)[1:])
            self._fixed_coefficients = memo
        return (policy.response.lag + period + age, *memo[2])

    def held(self, t: float, delta: float, w: float, width: float) -> tuple[float, float, float]:
        """δ and the blend width may rise at once but fall no faster than the vehicle can
        shed approach speed (a_e): d δ/dt = (dδ/dw)·a_e. Measured w falls as soon as the
        vehicle starts to turn away; letting δ follow it at once made the field swing back
        toward the obstacle (Θ 0.37 -> 0.75 in one tick) and chatter."""
        policy = self.policy
        last = self._hold
        if policy is None or last is None or not t > last[0]:
            self._hold = (t, delta, w, width)
            return delta, w, width
        dt = t - last[0]
        resp = policy.response
        d_rate = resp.accel * (resp.lag + policy.period + policy.state_age) + last[2]
        w_rate = resp.accel
        width_rate = 2.0 * self.params.v_r
        held = (
            max(delta, last[1] - d_rate * dt),
            max(w, last[2] - w_rate * dt),
            max(width, last[3] - width_rate * dt),
        )
        self._hold = (t, *held)
        return held

    def tick(
        self,
        t: float,
        p: np.ndarray,
        points: np.ndarray,
        velocities: np.ndarray,
        vel: np.ndarray | None,
        state_age: float | None,
        uncertainty: np.ndarray | None = None,
    ) -> tuple[Margin, np.ndarray, FieldParams | None]:
        """One tick: (the held margin, the points displaced by (L4), the inflated params or
        None). The field is then evaluated at p for those points and params."""
        policy = self.measured_policy(t, state_age)
        now = self.margin(p, points, velocities, vel, policy, uncertainty)
        held, params = self.hold(t, now)
        if params is None:
            return held, points, None
        return held, displaced_points(p, points, now), params

    def hold(self, t: float, now: Margin) -> tuple[Margin, FieldParams | None]:
        """The held margin of this tick from the margin ``now`` of this instant, and the
        field's inflated parameters (None, and NO_MARGIN, while δ is 0)."""
        delta, w, width = self.held(t, now.delta, now.approach_speed, now.width)
        if not delta > 0.0:
            return NO_MARGIN, None
        return Margin(delta, w, width, now.per_point), inflated_params(self.params, delta, width)

    def feedforward_threshold(self, delta: float) -> float:
        """The Θ from which dF/dt is fed forward at held margin δ (see
        :meth:`feedforward_allowed`): −inf without a margin, 1 in the clear, +inf (never)
        while δ > 0."""
        if not self.active:
            return -math.inf
        return 1.0 if delta == 0.0 else math.inf

    def feedforward_allowed(self, delta: float, Theta: float) -> bool:
        """With a vehicle margin, dF/dt is fed forward only in the clear (δ = 0, Θ = 1).

        The margin is sized from responses to setpoint *steps* without feed-forward
        (vehicle_model (L1)). Near an obstacle dF/dt along the ideal flow is large and
        points where the single integrator would go, not where the lagging vehicle
        must turn: measured, it saturated the velocity loop's acceleration and held
        the radial response back for 0.4 s. On the curve it lowers the path error.
        """
        if not self.active:
            return True
        return float(Theta) >= self.feedforward_threshold(delta)


class OuterLoop:
    """The law for one vehicle following ``curve`` with ``method``'s field (see module doc)."""

    def __init__(
        self,
        curve: Curve,
        params: FieldParams,
        config: OuterLoopConfig,
        *,
        method: str = "safe",
        reverse: bool = False,
    ) -> None:
        from flightvf.safe_field import METHODS

        if method not in METHODS:
            raise ValueError(f"method: one of {sorted(METHODS)}, got {method!r}")
        if curve.n != config.dimension:
            raise ValueError(f"curve is {curve.n}-D, config.dimension is {config.dimension}")
        self.curve = curve
        self.params = params
        self.config = config
        self.method = method
        self.reverse = reverse
        self._field = METHODS[method]
        self.laps = LapCounter()
        self.governor = MarginGovernor(params, config.margin)
        self._workspace = tick_kernel.TickWorkspace()

    def field(
        self, p: np.ndarray, t: float, points, velocities, *, terms: bool = False, params=None
    ):
        """F(p, t) (or its terms) for the obstacle samples, warm-started from the last s*."""
        return self._field(
            p, t, self.curve, points, velocities, self.params if params is None else params,
            reverse=self.reverse, s_prev=self.laps.s_prev, terms=terms,
        )  # fmt: skip

    def margin(
        self,
        p: np.ndarray,
        points: np.ndarray,
        velocities: np.ndarray,
        vel: np.ndarray | None,
    ) -> Margin:
        """The margin at p for this instant, without touching the tick's state."""
        return self.governor.margin(p, points, velocities, vel)

    def step(
        self,
        t: float,
        pos: np.ndarray,
        points: np.ndarray,
        velocities: np.ndarray,
        vel: np.ndarray | None = None,
        state_age: float | None = None,
        position_cov: np.ndarray | None = None,
        *,
        compiled: bool = True,
    ) -> LoopOutput:
        """One tick at world position ``pos`` (3,), velocity ``vel`` (3,) if known, with
        obstacle samples (N, n); ``state_age`` (s), the measured age of pos and vel;
        ``position_cov`` (N, n, n), each sample's position covariance, if known (its 3σ
        along the line of sight adds to that point's margin).

        ``compiled``: where the inputs are its case, the tick in two compiled passes
        (flightvf.tick_kernel, same numbers); False: the steps one by one below, the
        reference it is tested against."""
        if compiled:
            out = self._step_compiled(t, pos, points, velocities, vel, state_age, position_cov)
            if out is not None:
                return out
        cfg = self.config
        n = cfg.dimension
        pos = np.asarray(pos, dtype=float)
        p = pos[:n]
        uncertainty = None
        try:
            if position_cov is not None and len(points):
                uncertainty = radial_bound(p, points, position_cov)
            mg, pts, params = self.governor.tick(
                t, p, points, velocities, vel, state_age, uncertainty
            )
            delta = mg.delta
            ft = self.field(p, t, pts, velocities, terms=True, params=params)
            F = np.asarray(ft.F, dtype=float)
            if not all_finite(F):
                raise FloatingPointError(f"F is not finite: {F!r}")
            accel = None
            if cfg.accel_feedforward and self.governor.feedforward_allowed(delta, ft.Theta):
                accel = accel_along_flow(
                    lambda q, tq, o: self.field(q, tq, o, velocities, params=params),
                    p, t, F, pts, velocities, cfg.dfdt_step,
                )  # fmt: skip
                if not all_finite(accel):
                    raise FloatingPointError(f"dF/dt is not finite: {accel!r}")
        except Exception as exc:  # noqa: BLE001 - any failure of the math must become a hold
            return LoopOutput(None, error=f"{type(exc).__name__}: {exc}")
        return self._output(pos, F, accel, ft, mg, _peak_speed(velocities), _largest(uncertainty))

    def _output(
        self,
        pos: np.ndarray,
        F: np.ndarray,
        accel: np.ndarray | None,
        ft: FieldTerms,
        mg: Margin,
        v_o: float,
        uncertainty: float,
    ) -> LoopOutput:
        """Steps 3-6 after the field: laps, the shaped setpoint, the tick's figures."""
        cfg = self.config
        s_star = ft.s_star
        self.laps.update(s_star if type(s_star) is float else float(np.asarray(s_star)))
        v, a3, saturated = shape_setpoint(F, accel, pos, cfg)
        policy = cfg.margin
        limit = (
            self.params.v_r if policy is None else min(self.params.v_r, policy.response.speed_max)
        )
        return LoopOutput(
            v, a3, F, ft, saturated, margin=mg.delta, approach_speed=mg.approach_speed,
            obstacle_speed=v_o, outside_envelope=v_o >= limit, uncertainty=uncertainty,
        )  # fmt: skip

    def _step_compiled(
        self, t, pos, points, velocities, vel, state_age, position_cov
    ) -> LoopOutput | None:
        """:meth:`step` through flightvf.tick_kernel, or None where the inputs are not its
        case (then the reference validates them and raises as before): the safe field on
        a curve the field kernel knows, finite p and t, float (N >= 1, n) C-contiguous
        points and velocities, covariances (N, n, n), a margin "approach" or none."""
        cfg = self.config
        n = cfg.dimension
        policy = cfg.margin
        active = policy is not None and policy.mode != "none"
        # Only for the field this loop was built with: a field replaced on the instance
        # (fault injection) or by a subclass, or another method, goes the reference way.
        if not tick_kernel.AVAILABLE or self._field is not safe_field or "field" in vars(self):
            return None
        if type(self).field is not OuterLoop.field:
            return None
        if active and policy.mode != "approach":
            return None
        data = field_kernel.curve_kernel_data(self.curve)
        if data is None or not _case(points, n) or not _case(velocities, n, points.shape):
            return None
        if type(t) is not float:
            try:
                t = float(t)
            except (TypeError, ValueError):
                return None
        pos = np.asarray(pos, dtype=float)
        if pos.shape != (3,) or not all(map(math.isfinite, pos.tolist())) or not math.isfinite(t):
            return None
        if position_cov is not None and not (
            type(position_cov) is np.ndarray
            and position_cov.dtype == np.float64
            and position_cov.shape == (len(points), n, n)
        ):
            return None
        p = pos[:n]
        v = p
        if active:
            if vel is None:
                return None
            v = np.ascontiguousarray(vel, dtype=float)[:n]
            if v.shape != (n,):
                return None
        gov = self.governor
        if gov.params is not self.params:
            return None
        ws = self._workspace.fit(len(points), n)
        try:
            coefficients = None
            if active:
                coefficients = gov.measured_coefficients(t, state_age)
            else:
                gov.measured_policy(t, state_age)  # the governor's clock, as the reference
            last, pol = gov._hold, gov.policy
            holding = pol is not None and last is not None and t > last[0]
            if not cfg.accel_feedforward:
                ff_mode = tick_kernel.FF_NEVER
            else:
                ff_mode = tick_kernel.FF_IN_THE_CLEAR if gov.active else tick_kernel.FF_ALWAYS
            s_prev = self.laps.s_prev
            rates, radii = gov.tick_constants()
            status, fed, largest, v_o, d_h, w_h, width_h, vec = tick_kernel.tick_pass(
                ws, p, t, data, points, velocities, v, position_cov,
                field_kernel.skew_matrix(self.params, n), field_kernel.params_vector(self.params),
                coefficients, (True, *last) if holding else (False, 0.0, 0.0, 0.0, 0.0),
                rates, radii, bool(self.reverse), ff_mode,
                math.nan if s_prev is None else float(s_prev), cfg.dfdt_step,
            )  # fmt: skip
            gov._hold = (t, d_h, w_h, width_h)
            if status == tick_kernel.BAD_CLEARANCE:
                inflated_params(self.params, d_h, width_h)  # raises as the reference's hold
                raise ArithmeticError(f"inflated clearance not valid: δ = {d_h!r}")
            field_kernel._raise_status(status)
            mg = Margin(d_h, w_h, width_h) if d_h > 0.0 else NO_MARGIN
            ft = terms_from_kernel(None, ws.sc, vec)
            F = ft.F
            accel = ws.accel if fed else None
            if not all_finite(F):
                raise FloatingPointError(f"F is not finite: {F!r}")
            if accel is not None and not all_finite(accel):
                raise FloatingPointError(f"dF/dt is not finite: {accel!r}")
        except Exception as exc:  # noqa: BLE001 - any failure of the math must become a hold
            return LoopOutput(None, error=f"{type(exc).__name__}: {exc}")
        return self._output(
            pos, F, accel, ft, mg, v_o, largest if position_cov is not None else 0.0
        )


def _case(a, n: int, shape: tuple[int, ...] | None = None) -> bool:
    """A float (N >= 1, n) C-contiguous array (of ``shape`` if given): the tick kernel's."""
    return (
        type(a) is np.ndarray
        and a.dtype == np.float64
        and a.ndim == 2
        and a.shape[1] == n
        and a.shape[0] > 0
        and a.flags.c_contiguous
        and (shape is None or a.shape == shape)
    )
