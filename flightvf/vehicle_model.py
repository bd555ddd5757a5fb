"""What a real vehicle adds to ṗ = F: its lag distance, and the safety margin that covers it.

Theorem 1 makes S^h = {B >= 0} forward invariant for the single integrator ṗ = F.
A multirotor does not fly ṗ = F: it flies a velocity setpoint u through its inner
loop (attitude, then thrust direction, then acceleration), so its velocity v
reaches a change of u late and at bounded acceleration. Along the way its position
falls behind (or runs ahead of) the single integrator by

    e(t) = ∫ (u − v) dt ,

and a change of the setpoint by w (m/s) leaves, once the vehicle has caught up, a
position deficit ‖e‖ that we bound from the identified closed loop by the
**lag distance**

    d(w) = w·τ_e + w² / (2·a_e)                                          (L1)

τ_e (s) is the response's effective dead time and lag, a_e (m/s²) the
acceleration it sustains; both are identified per airframe from step responses
of the simulator (``sim.identify``) as the smallest pair whose d(w) bounds every
measured deficit (speed-up and braking steps, horizontal and vertical, up to the
airframe's speed limit). The first term dominates small changes (a linear lag
with time constant τ leaves w·τ), the second large ones (saturated acceleration).

**The margin.** Near an obstacle the radial component of the relative velocity is
what matters: the distance r_i = ‖p − o_i‖ to obstacle point o_i shrinks at

    w_i = max(0, −u_i·v + ‖ȯ_i‖),   u_i = (p − o_i)/r_i                  (L2)

with the vehicle's measured velocity v and the point's full speed: an obstacle
that passes by now may turn toward the vehicle within its lag (an orbiting
obstacle does; with the radial component −u_i·ȯ_i instead of ‖ȯ_i‖ the
measured violation rate was 4 in 150 runs, see docs/safety-on-the-vehicle.md).
Each point is judged on its own w_i: a fast obstacle behind a slow, nearer one is
what the smooth distance's gradient would hide.
If the field asked, at distance r, for the approach to stop, the vehicle would
still close d(w) + w·(T + t_s) before it did: T is the outer-loop period (the
setpoint is held that long) and t_s the age of the state it was computed from.
A position uncertainty σ of the obstacle estimate adds directly. So the field is
evaluated for the inflated clearance

    λ_e = λ + δ,   δ = d(w) + w·(T + t_s) + σ                            (L3)

with δ the largest δ_i = δ(w_i) among the points within reach, r_i − λ <
δ_i + (r_in0 − λ) (those the inflated field already avoids), and, so that the
blend (29) keeps its width in metres rather than shrinking as λ_e grows, the
blend distances move out by δ as well:
r_in = √(2 B_in + λ²) → r_in + δ, likewise r_in0, and
B_in,e = ½((r_in + δ)² − λ_e²), B_in0,e = ½((r_in0 + δ)² − λ_e²).

Argument. Let the vehicle reach the level set B_e = 0 (distance λ_e, as far as D^h
measures distance) with approach speed w. From there the field asks for no
approach (C^h(p, F, t) >= 0 at B_e = 0, Lemma 3 and (37)), i.e. a change of the
radial velocity by at most w, which the vehicle completes within d(w) + w(T + t_s)
by (L1). It therefore stays farther than λ_e − δ = λ. While it approaches more
slowly, δ is smaller and the field lets it closer, but never closer than the
distance it can still stop in. The assumptions are the ones of (L1): the inner loop
behaves as identified (no wind gust or actuator failure beyond it), the field's
radial demand changes by at most the approach speed (true within Assumption 3,
where ‖Ψ^h‖ = v_r and Ψ^h never asks for approach below B_e = 0), and a_e is
available for the radial change — the blend asks for tangential changes too, so the
identification takes a_e from the saturated *norm* of the acceleration.

**Each point its own margin.** δ is the largest δ_i, and inflating λ by δ gives every
point that margin. Between two obstacles that is wrong in a way that matters: the
slow one weighs on D^h as if it approached as fast as the fast one, and the field
flees it into the other. So the points are displaced before the field is evaluated,

    o_i' = o_i − (δ − δ_i)·u_i                                           (L4)

which keeps each point at its own λ + δ_i (:func:`displaced_points`).

Two choices of w are offered and compared in docs/safety-on-the-vehicle.md:
``"approach"`` uses the measured w (L2) every tick; ``"worst"`` the worst case
w = v_r + max ‖ȯ_i‖ for the whole flight (a constant λ_e, so Theorem 1 applies
to the inflated field as it stands, at a large price in path error).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flightvf.coverage import blind_gaps, covered_degrees, hiding_distance
from flightvf.margin_kernel import displaced, point_margins, radial_variances
from flightvf.params import MARGIN_MODES, FieldParams

__all__ = [
    "VehicleResponse",
    "MarginPolicy",
    "MARGIN_MODES",
    "lag_distance",
    "approach_speeds",
    "Margin",
    "NO_MARGIN",
    "required_margin",
    "margin_coefficients",
    "displaced_points",
    "radial_bound",
    "blend_width",
    "safety_margin",
    "safety_margin_array",
    "inflated_params",
    "inflated_params_vector",
    "EnvelopeCheck",
    "check_envelope",
]


def _positive(name: str, value: float, *, zero_ok: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not zero_ok):
        rule = ">= 0" if zero_ok else "> 0"
        raise ValueError(f"{name}: must be finite and {rule}, got {value!r}")
    return v


@dataclass(frozen=True)
class VehicleResponse:
    """The identified closed-loop response of a vehicle to velocity setpoints (L1).

    ``lag`` τ_e (s) and ``accel`` a_e (m/s²) bound the lag distance d(w);
    ``speed_max`` (m/s) is the fastest the vehicle flies, ``radius`` (m) its body
    radius (the mission check warns when λ does not cover it).
    """

    lag: float
    accel: float
    speed_max: float
    radius: float = 0.0

    def __post_init__(self) -> None:
        _positive("lag", self.lag, zero_ok=True)
        _positive("accel", self.accel)
        _positive("speed_max", self.speed_max)
        _positive("radius", self.radius, zero_ok=True)


@dataclass(frozen=True)
class MarginPolicy:
    """How the outer loop sizes the margin δ (L3).

    ``mode``: "approach" (measured approach speed, the default), "worst" (the
    constant worst case v_r + max obstacle speed) or "none" (the single
    integrator's field, Theorem 1 as in the paper). ``period`` T and
    ``state_age`` t_s in seconds; ``position_sigma`` σ in metres.
    """

    response: VehicleResponse
    mode: str = "approach"
    period: float = 0.02
    state_age: float = 0.0
    position_sigma: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MARGIN_MODES:
            raise ValueError(f"mode: one of {list(MARGIN_MODES)}, got {self.mode!r}")
        _positive("period", self.period, zero_ok=True)
        _positive("state_age", self.state_age, zero_ok=True)
        _positive("position_sigma", self.position_sigma, zero_ok=True)

    def with_delays(self, period: float, state_age: float) -> MarginPolicy:
        """A copy with the measured T and t_s, those two validated as in
        ``__post_init__`` (the rest is this policy's, valid already). The outer loop
        builds one on most ticks (a tick interval is rarely exactly the period)."""
        new = object.__new__(MarginPolicy)
        for name in self.__dataclass_fields__:
            object.__setattr__(new, name, getattr(self, name))
        object.__setattr__(new, "period", _positive("period", period, zero_ok=True))
        object.__setattr__(new, "state_age", _positive("state_age", state_age, zero_ok=True))
        return new


def lag_distance(w: float, response: VehicleResponse) -> float:
    """d(w) = w·τ_e + w²/(2 a_e) (L1): the position deficit a setpoint change w leaves."""
    w = max(float(w), 0.0)
    return w * response.lag + w * w / (2.0 * response.accel)


def approach_speeds(
    p: np.ndarray, points: np.ndarray, velocities: np.ndarray, velocity: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(r_i, w_i) per obstacle point (L2): distance and how fast it can shrink, w_i >= 0.

    w_i = max(0, −u_i·v + ‖ȯ_i‖) with u_i = (p − o_i)/r_i: the vehicle's *measured*
    radial velocity, and the point's full speed in whatever direction it turns.
    """
    d = np.asarray(p, dtype=float)[None, :] - points
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    speed = np.sqrt(np.einsum("ij,ij->i", velocities, velocities))
    with np.errstate(invalid="ignore", divide="ignore"):
        w = -np.einsum("ij,j->i", d, np.asarray(velocity, dtype=float)) / r + speed
    w = np.where(np.isfinite(w) & (w > 0.0), w, 0.0)
    return r, w


def _blend_radii(params: FieldParams) -> tuple[float, float]:
    """(r_in, r_in0): the distances where the blend (29) starts and ends, √(2 B + λ²)."""
    lam2 = params.lam * params.lam
    return math.sqrt(2.0 * params.B_in + lam2), math.sqrt(2.0 * params.B_in0 + lam2)


def blend_width(w, params: FieldParams, response: VehicleResponse):
    """The blend's width in metres for approach speed w: max(r_in0 − r_in, 2 v_r w / a_e).

    Across the blend (29) the field turns from Φ to Ψ^h, a change of up to 2 v_r; at
    approach speed w it is crossed in width / w seconds, so the acceleration it asks for
    is about 2 v_r w / width — within a_e when the width is at least 2 v_r w / a_e
    (the paper's B_in, B_in0 give 0.13 m at λ = 0.1: 15 m/s² at 1 m/s).
    """
    r_in, r_in0 = _blend_radii(params)
    base = r_in0 - r_in
    return np.maximum(base, 2.0 * params.v_r * np.asarray(w, dtype=float) / response.accel)


@dataclass(frozen=True)
class Margin:
    """The vehicle margin of one tick: δ (L3), the w it was sized for, the blend width,
    and every obstacle point's own share δ_i (L4).

    ``delta`` = max_i δ_i is the clearance added to λ; ``per_point`` (N,) holds the
    ramped δ_i of each point (None when no point asks for a margin).
    """

    delta: float = 0.0
    approach_speed: float = 0.0
    width: float = 0.0
    per_point: np.ndarray | None = field(default=None, compare=False)


NO_MARGIN = Margin()


def margin_coefficients(
    params: FieldParams, policy: MarginPolicy
) -> tuple[float, float, float, float, float, float, float]:
    """The constants of :func:`required_margin`'s compiled pass (flightvf.margin_kernel):
    (τ_e + T + t_s, 1/(2 a_e), σ, r_in − λ, r_in0 − r_in, 2 v_r/a_e, λ)."""
    resp = policy.response
    lam = params.lam
    r_in, r_in0 = _blend_radii(params)
    return (
        resp.lag + policy.period + policy.state_age,
        1.0 / (2.0 * resp.accel),
        policy.position_sigma,
        r_in - lam,
        r_in0 - r_in,
        2.0 * params.v_r / resp.accel,
        lam,
    )


def required_margin(
    p: np.ndarray,
    points: np.ndarray,
    velocities: np.ndarray,
    velocity: np.ndarray,
    params: FieldParams,
    policy: MarginPolicy,
    uncertainty: np.ndarray | None = None,
    *,
    compiled: bool = True,
) -> Margin:
    """The margin for this instant (L3): the largest δ_i any obstacle point asks for, the
    approach speed it was sized for, the blend width for that speed, and every δ_i.

    Every point is judged on its own approach speed, so a fast obstacle far away is
    not hidden behind a slow one nearby (D^h and its gradient are dominated by the
    nearest points). A point asks for its δ_i = δ(w_i) once it is within reach of the
    inflated field, r_i − λ <= δ_i + (r_in − λ) + width_i (where that field starts to
    avoid it; r_in = √(2 B_in + λ²)); over one more width before that its share ramps
    up from 0, so δ is continuous in p.

    ``uncertainty`` (N,), metres, bounds each point's position error (e.g. 3σ of its
    track's covariance): it adds to that point's δ_i as σ does in (L3).

    ``compiled``: one compiled pass over the points (flightvf.margin_kernel); False runs
    the numpy expressions below, the reference it is tested against.
    """
    if len(points) == 0:
        return NO_MARGIN
    lam = params.lam
    if compiled:
        rows = point_margins(
            p, points, velocities, velocity, uncertainty, margin_coefficients(params, policy)
        )
        asked = rows[:, 3]
        k = int(np.argmax(asked))
        if not asked[k] > 0.0:
            return NO_MARGIN
        return Margin(float(asked[k]), float(rows[k, 1]), float(rows[k, 2]), asked.copy())
    r, w = approach_speeds(p, points, velocities, velocity)
    delta = safety_margin_array(w, policy)
    if uncertainty is not None:
        delta = delta + np.maximum(np.asarray(uncertainty, dtype=float), 0.0)
    width = blend_width(w, params, policy.response)
    reach = _blend_radii(params)[0] - lam + width
    ramp = np.clip((delta + reach + width - (r - lam)) / width, 0.0, 1.0)
    asked = delta * ramp
    k = int(np.argmax(asked))
    if not asked[k] > 0.0:
        return NO_MARGIN
    return Margin(float(asked[k]), float(w[k]), float(width[k]), asked)


def radial_bound(
    p: np.ndarray,
    points: np.ndarray,
    position_cov: np.ndarray,
    k: float = 3.0,
    *,
    compiled: bool = True,
) -> np.ndarray:
    """k·σ_r,i per point (m): k standard deviations of the error of the distance r_i.

    To first order the distance error is u_i·(ô_i − o_i), u_i = (p − o_i)/r_i, so its
    variance is u_iᵀ P_i u_i with P_i the point's position covariance (N, n, n). Along u_i
    is what (L3) needs: the trace would charge the error across the line of sight too
    (measured: a static L tracked from poses got 6.4 cm from the trace, where the
    distance's own 3σ is smaller by up to √n).
    """
    if compiled:
        return radial_variances(p, points, position_cov, k)
    P = np.asarray(position_cov, dtype=float)
    d = np.asarray(p, dtype=float)[None, :] - points
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    u = np.divide(d, r[:, None], out=np.zeros_like(d), where=r[:, None] > 0.0)
    var = np.einsum("ij,ijk,ik->i", u, P, u)
    # At r = 0 there is no line of sight: the trace stands in (>= the variance along
    # any direction).
    var = np.where(r > 0.0, var, np.einsum("ijj->i", P))
    return k * np.sqrt(np.maximum(var, 0.0))


def displaced_points(
    p: np.ndarray, points: np.ndarray, margin: Margin, *, compiled: bool = True
) -> np.ndarray:
    """Each point's own margin (L4): o_i' = o_i − (δ − δ_i)·u_i, u_i = (p − o_i)/r_i.

    The field is evaluated for one clearance λ_e = λ + δ, δ = max_i δ_i. Inflating λ
    alone gives every point the largest margin, so a slow obstacle weighs on D^h as if
    it approached as fast as the fastest one: measured, a vehicle between two closing
    obstacles fled the slow, nearer one into the fast one (run 1746 of vehicle-cf2x,
    3.5 cm inside λ). Moving each point away from the vehicle by δ − δ_i makes
    ‖p − o_i'‖ − λ_e = r_i − λ − δ_i: every point is kept at its own margin. At p the
    displaced points give D^h, ∇D^h and ∂D^h/∂t of the distances r_i + (δ − δ_i)
    exactly: ∇½‖p − o_i'‖² = (r_i + δ − δ_i)·u_i, and ȯ_i' = ȯ_i moves it at the same
    radial rate.

    ``compiled``: one compiled pass (flightvf.margin_kernel); False runs the numpy
    expressions below, the reference it is tested against.
    """
    if margin.per_point is None or not margin.delta > 0.0 or len(points) == 0:
        return points
    if compiled:
        return displaced(p, points, margin.delta, margin.per_point)
    pts = np.asarray(points, dtype=float)
    d = np.asarray(p, dtype=float)[None, :] - pts
    r = np.sqrt(np.einsum("ij,ij->i", d, d))
    shift = np.maximum(margin.delta - margin.per_point, 0.0)
    # At r = 0 there is no direction to move along; the point stays (it is inside λ).
    scale = np.divide(shift, r, out=np.zeros_like(r), where=r > 0.0)
    return pts - scale[:, None] * d


def safety_margin_array(w: np.ndarray, policy: MarginPolicy) -> np.ndarray:
    """:func:`safety_margin` for an array of approach speeds."""
    w = np.maximum(np.asarray(w, dtype=float), 0.0)
    resp = policy.response
    return (
        w * (resp.lag + policy.period + policy.state_age)
        + w * w / (2.0 * resp.accel)
        + policy.position_sigma
    )


def safety_margin(w: float, policy: MarginPolicy) -> float:
    """δ = d(w) + w·(T + t_s) + σ (L3), in metres."""
    w = max(float(w), 0.0)
    return (
        lag_distance(w, policy.response)
        + w * (policy.period + policy.state_age)
        + policy.position_sigma
    )


def _inflated_clearance(
    params: FieldParams, delta: float, width: float | None
) -> tuple[float, float, float]:
    """(λ + δ, B_in, B_in0) of :func:`inflated_params`, unvalidated."""
    lam = params.lam
    r_in, r_in0 = _blend_radii(params)
    width = r_in0 - r_in if width is None else max(float(width), r_in0 - r_in)
    lam_e = lam + delta
    r_in_e = r_in + delta
    r_in0_e = r_in_e + width
    return (
        lam_e,
        0.5 * (r_in_e * r_in_e - lam_e * lam_e),
        0.5 * (r_in0_e * r_in0_e - lam_e * lam_e),
    )


def inflated_params(params: FieldParams, delta: float, width: float | None = None) -> FieldParams:
    """The field's parameters for clearance λ + δ (L3): r_in moves out by δ, and the blend
    ends ``width`` beyond it (default: its own width, r_in0 − r_in)."""
    if not delta > 0.0:
        return params
    return params.with_clearance(*_inflated_clearance(params, delta, width))


def inflated_params_vector(params: FieldParams, delta: float, width: float) -> np.ndarray:
    """:func:`inflated_params` as the field kernel's parameter vector
    (flightvf.field_kernel.params_vector): the same numbers, without building a
    FieldParams on every tick. Invalid values raise as :func:`inflated_params` does."""
    lam_e, B_in, B_in0 = _inflated_clearance(params, delta, width)
    ok = 0.0 < lam_e < math.inf and 0.0 < B_in < B_in0 < math.inf
    if not (delta > 0.0 and ok):
        q = inflated_params(params, delta, width)  # raises as it does if invalid
        return np.array([q.v_r, q.k_G, q.lam, q.B_in, q.B_in0, q.k_B, q.h])
    return np.array([params.v_r, params.k_G, lam_e, B_in, B_in0, params.k_B, params.h])


@dataclass(frozen=True)
class EnvelopeCheck:
    """Whether the vehicle can be made safe for a mission's speeds (:func:`check_envelope`).

    ``inside`` is False when a rule that the margin cannot cover fails (``reasons``);
    ``warnings`` do not leave the envelope but the user should know them. ``worst_w`` is
    the worst approach speed v_r + v_o and ``worst_margin`` δ(worst_w) (L3): the distance
    the field keeps beyond λ against a head-on approach.
    """

    inside: bool
    reasons: tuple[str, ...]
    warnings: tuple[str, ...]
    worst_w: float
    worst_margin: float


def check_envelope(
    params: FieldParams,
    policy: MarginPolicy,
    obstacle_speed: float,
    max_speed: float | None = None,
    coverage: Sequence[Sequence[float]] | None = None,
    half_width: float = math.inf,
) -> EnvelopeCheck:
    """The envelope the airframe can make safe, with the numbers.

    Outside: v_r above the vehicle's speed (it cannot fly the field); an obstacle at or
    above the vehicle's speed (it cannot be outrun, whatever the margin); an obstacle at
    or above v_r (Assumption 3: Ψ^h cannot escape it, η = 0); a setpoint clamp below v_r
    (the clamp cuts Ψ^h, which needs v_r to escape); a blind gap of the obstacle sensor
    (``coverage``, arcs in degrees, flightvf.coverage) in which the thinnest obstacle
    (``half_width`` ρ, m) hides nearer than the reach of the field for the worst
    approach, r_in + δ(w) + 2·width(w). Warnings: λ below the body radius (λ is centre
    to surface, so the body touches first).
    """
    resp = policy.response
    v_r, v_o = float(params.v_r), float(obstacle_speed)
    reasons: list[str] = []
    warnings: list[str] = []
    if v_r > resp.speed_max:
        reasons.append(f"v_r {v_r:g} m/s is above the vehicle's speed {resp.speed_max:g} m/s")
    if v_o >= resp.speed_max:
        reasons.append(
            f"an obstacle moves at {v_o:.3g} m/s, not slower than the vehicle "
            f"({resp.speed_max:g} m/s): it cannot be outrun"
        )
    if v_o >= v_r:
        reasons.append(
            f"an obstacle moves at {v_o:.3g} m/s >= v_r {v_r:g} m/s (Assumption 3: the "
            "obstacle field cannot escape it)"
        )
    if max_speed is not None and max_speed < v_r:
        reasons.append(f"max_speed {max_speed:g} m/s clamps the field below v_r {v_r:g} m/s")
    if params.lam < resp.radius:
        warnings.append(
            f"lam {params.lam:g} m is below the body radius {resp.radius:g} m: lam is measured "
            "from the vehicle's centre, so the body touches before lam is reached"
        )
    w = v_r + v_o
    margin = safety_margin(w, policy)
    if coverage is not None:
        reach = _blend_radii(params)[0] + margin + 2.0 * float(blend_width(w, params, resp))
        for start, width in blind_gaps(coverage):
            hide = hiding_distance(width, half_width)
            if hide < reach:
                reasons.append(
                    f"the obstacle sensor is blind over {width:.4g} deg from {start:.4g} deg "
                    f"(of {covered_degrees(coverage):.4g} deg seen): an obstacle of half-width "
                    f"{half_width:.3g} m hides there beyond {hide:.3g} m, nearer than the "
                    f"{reach:.3g} m from which the field must see it"
                )
    return EnvelopeCheck(not reasons, tuple(reasons), tuple(warnings), w, margin)
