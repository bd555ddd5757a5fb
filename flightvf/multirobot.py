"""Centralised multi-robot safe field in configuration space (paper §IV-A4, spec §6).

k agents with positions p_i ∈ R^m are stacked into one configuration
p = [p_1ᵀ … p_kᵀ]ᵀ ∈ R^{km}, and the single-robot safe field F (32) is applied
to p. Collisions become a *forbidden set in configuration space*:

* **Agent coincidence** O_S = {p : p_i = p_j for all i, j ∈ S}, |S| ≥ 2. For a
  pair S = {i, j} the nearest point of O_ij to p puts both agents at their
  midpoint, and dist(p, O_ij) = ‖p_i − p_j‖/√2. Sets with |S| ≥ 3 lie inside
  the pair sets (O_123 ⊂ O_12), so by default only the k(k−1)/2 pairs are
  used; ``include_higher_order=True`` adds all 2^k − k − 1 sets of the paper.
* **Workspace walls** per agent, {p : n·p_i = b} (the paper's Robotarium runs:
  x_i = x_max and the like); dist(p, ·) = |n·p_i − b|.
* **Workspace obstacles lifted** to configuration space: a workspace point o
  becomes {p : p_i = o} for each agent i; dist(p, ·) = ‖p_i − o‖.

All are affine subspaces, so their nearest points are closed-form
projections, and (as the paper notes) points are easily sampled *around* the
nearest point for the sum of the smooth distance (10). The samples come in
± pairs along directions inside the set, which makes the parallel part of the
gradient cancel: the ∇D^h computed with the samples held fixed equals the
exact gradient of D^h(p) with the samples re-centred at every p (checked in
the tests). In the joint configuration space the coincidence sets and the
walls do not move, so their sample velocities are 0 — the agents' own motion
is the motion of p, which the joint field already controls; only lifted
moving obstacles carry a velocity (ȯ in the block of agent i).

Physical separation ρ between agent centres is the user's input; the
configuration-space margin is λ = ρ/√2 (:func:`rho_to_lambda`, the one
place). The same λ then applies to walls and lifted obstacles, for which the
configuration distance *equals* the workspace distance: an agent centre keeps
≥ ρ/√2 from them (more than the body radius ρ/2). A wall may state its own
centre clearance; its subspace is then shifted so that the clearance is
exact.

Speed: ‖F‖ = v_r in R^{km}, so every agent's speed is ≤ v_r, and about
v_r/√k when all agents move alike.

Pure numpy; no I/O. The per-agent setpoints of one joint field come from
:meth:`MultiRobotSystem.velocities` / :func:`multi_robot_field` as a (k, m)
array, for the kinematic runner, the simulator and the commander alike.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from flightvf.curves import Curve
from flightvf.params import FieldParams, ParameterError, default_skew
from flightvf.safe_field import safe_field
from flightvf.smooth_distance import smooth_distance

__all__ = [
    "MultiRobotError",
    "rho_to_lambda",
    "lambda_to_rho",
    "ConfigurationSpace",
    "JointCurve",
    "joint_skew",
    "coincidence_members",
    "AgentCoincidence",
    "WorkspaceWall",
    "box_walls",
    "LiftedObstacle",
    "AgentAtPoint",
    "AgentWall",
    "MultiRobotSystem",
    "multi_robot_field",
    "pairwise_distances",
    "wall_distances",
]

SQRT2 = math.sqrt(2.0)
WORKSPACE_DIMENSIONS = (2, 3)


class MultiRobotError(ValueError):
    """Invalid multi-robot input (k, m, ρ, shapes, sets); the message names it."""


# ----------------------------------------------------------------------------- ρ ↔ λ
def rho_to_lambda(rho: float) -> float:
    """Configuration-space margin λ = ρ/√2 for a physical separation ρ (spec §6).

    dist(p, O_ij) = ‖p_i − p_j‖/√2, so keeping p at least λ from the pair set
    O_ij = {p_i = p_j} keeps agents i and j at least √2·λ = ρ apart. This is
    the one place the conversion is made.
    """
    x = _positive_finite("rho", rho)
    return x / SQRT2


def lambda_to_rho(lam: float) -> float:
    """Inverse of :func:`rho_to_lambda`: ρ = √2·λ."""
    return _positive_finite("lam", lam) * SQRT2


def _positive_finite(name: str, value: object) -> float:
    if isinstance(value, bool):
        raise MultiRobotError(f"{name} must be a real number > 0, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise MultiRobotError(f"{name} must be a real number > 0, got {value!r}") from None
    if not math.isfinite(x) or x <= 0.0:
        raise MultiRobotError(f"{name} must be finite and > 0, got {value!r}")
    return x


def _count(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MultiRobotError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise MultiRobotError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


# ------------------------------------------------------------ configuration space
class ConfigurationSpace:
    """R^{km} for k agents in R^m: agent i occupies coordinates [i·m, (i+1)·m).

    ``k`` ≥ 1 agents; ``m`` ∈ {2, 3} (planar robots or drones).
    """

    def __init__(self, k: int, m: int):
        self.k = _count("k (number of agents)", k, 1)
        m_int = _count("m (workspace dimension)", m, 1)
        if m_int not in WORKSPACE_DIMENSIONS:
            raise MultiRobotError(f"m (workspace dimension) must be 2 or 3, got {m!r}")
        self.m = m_int
        self.n = self.k * self.m

    def __repr__(self) -> str:
        return f"ConfigurationSpace(k={self.k}, m={self.m})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ConfigurationSpace) and (self.k, self.m) == (other.k, other.m)

    def __hash__(self) -> int:
        return hash((self.k, self.m))

    @property
    def pairs(self) -> list[tuple[int, int]]:
        """All pairs (i, j), i < j: k(k−1)/2 of them."""
        return list(itertools.combinations(range(self.k), 2))

    @property
    def n_pairs(self) -> int:
        return self.k * (self.k - 1) // 2

    @property
    def n_coincidence_sets(self) -> int:
        """The paper's count Σ_{i=2}^{k} C(k, i) = 2^k − k − 1."""
        return 2**self.k - self.k - 1

    def block(self, i: int) -> slice:
        """The coordinates of agent i in p."""
        if not 0 <= i < self.k:
            raise MultiRobotError(f"agent index must be in [0, {self.k}), got {i}")
        return slice(i * self.m, (i + 1) * self.m)

    def stack(self, positions) -> np.ndarray:
        """Positions (..., k, m) → configurations (..., km)."""
        P = np.asarray(positions, dtype=float)
        if P.ndim < 2 or P.shape[-2:] != (self.k, self.m):
            raise MultiRobotError(
                f"positions must have shape (..., {self.k}, {self.m}), got {P.shape}"
            )
        return P.reshape(P.shape[:-2] + (self.n,))

    def unstack(self, p) -> np.ndarray:
        """Configurations (..., km) → positions (..., k, m)."""
        x = np.asarray(p, dtype=float)
        if x.ndim < 1 or x.shape[-1] != self.n:
            raise MultiRobotError(f"configuration must have shape (..., {self.n}), got {x.shape}")
        return x.reshape(x.shape[:-1] + (self.k, self.m))


def pairwise_distances(positions) -> np.ndarray:
    """‖p_i − p_j‖ for all pairs i < j, in ``itertools.combinations`` order.

    positions (..., k, m) → (..., k(k−1)/2).
    """
    P = np.asarray(positions, dtype=float)
    I, J = np.triu_indices(P.shape[-2], 1)
    return np.linalg.norm(P[..., I, :] - P[..., J, :], axis=-1)


# ------------------------------------------------------------------- joint curve
class JointCurve(Curve):
    """The joint target curve c(s, t) = [c_1(σ_1 s + φ_1, t); …; c_k(σ_k s + φ_k, t)] ∈ R^{km}.

    Each agent has its own curve c_i in R^m (all with the same m), a phase
    offset φ_i and a direction σ_i ∈ {+1, −1} (−1 runs the curve backwards,
    as the opposite-direction agents of the paper's Fig. 4). The joint curve
    is closed with period 2π because every c_i is. Its witness point s* is
    one parameter for all agents: the field steers them to their places on
    their curves *together*.
    """

    def __init__(self, curves: Sequence[Curve], phases=None, directions=None):
        curves = list(curves)
        if not curves:
            raise MultiRobotError("JointCurve needs at least one agent curve")
        m = getattr(curves[0], "n", None)
        for i, c in enumerate(curves):
            if getattr(c, "n", None) != m:
                raise MultiRobotError(
                    f"agent curve {i} has dimension {getattr(c, 'n', None)}, expected {m}"
                )
        k = len(curves)
        self.space = ConfigurationSpace(k, m)
        self.curves = curves
        self.phases = _per_agent("phases", phases, k, 0.0)
        dirs = _per_agent("directions", directions, k, 1.0)
        if not np.all(np.isin(dirs, (-1.0, 1.0))):
            raise MultiRobotError(f"directions must be +1 or -1, got {dirs.tolist()}")
        self.directions = dirs
        self.n = self.space.n
        self.static = all(bool(getattr(c, "static", False)) for c in curves)
        self.coarse_samples = max(int(getattr(c, "coarse_samples", 64)) for c in curves)

    @classmethod
    def shared(
        cls, curve: Curve, k: int, *, phases=None, directions: str | Sequence[float] = "same"
    ) -> JointCurve:
        """All k agents on one curve.

        ``phases`` default to equal spacing 2π·i/k. ``directions`` is
        ``"same"`` (all +1), ``"opposite"`` (alternating +1, −1, +1, …: the
        paper's Fig. 4) or an explicit sequence of ±1.
        """
        k = _count("k (number of agents)", k, 1)
        if phases is None:
            phases = 2.0 * np.pi * np.arange(k) / k
        if isinstance(directions, str):
            if directions == "same":
                directions = np.ones(k)
            elif directions == "opposite":
                directions = np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
            else:
                raise MultiRobotError(
                    f"directions must be 'same', 'opposite' or a sequence, got {directions!r}"
                )
        return cls([curve] * k, phases=phases, directions=directions)

    def _args(self, s: np.ndarray) -> list[np.ndarray]:
        return [d * s + ph for d, ph in zip(self.directions, self.phases)]

    def _value(self, s, t):
        return np.hstack([c._value(a, t) for c, a in zip(self.curves, self._args(s))])

    def _c_s(self, s, t):
        return np.hstack(
            [d * c._c_s(a, t) for c, d, a in zip(self.curves, self.directions, self._args(s))]
        )

    def _c_ss(self, s, t):
        # σ² = 1
        return np.hstack([c._c_ss(a, t) for c, a in zip(self.curves, self._args(s))])

    def _c_t(self, s, t):
        return np.hstack([c._c_t(a, t) for c, a in zip(self.curves, self._args(s))])

    def _c_st(self, s, t):
        return np.hstack(
            [d * c._c_st(a, t) for c, d, a in zip(self.curves, self.directions, self._args(s))]
        )

    def _jet(self, s, t):
        jets = [c._jet(a, t) for c, a in zip(self.curves, self._args(s))]
        value = np.hstack([j[0] for j in jets])
        c_s = np.hstack([d * j[1] for d, j in zip(self.directions, jets)])
        c_ss = np.hstack([j[2] for j in jets])
        return value, c_s, c_ss

    def agent_curve_points(self, i: int, t: float = 0.0, K: int = 2048) -> np.ndarray:
        """K points of agent i's workspace curve at time t (for distances and plots)."""
        s = np.linspace(0.0, 2.0 * np.pi, K, endpoint=False)
        return self.curves[i]._value(s, float(t))


def _per_agent(name: str, values, k: int, default: float) -> np.ndarray:
    if values is None:
        return np.full(k, default)
    a = np.asarray(values, dtype=float).ravel()
    if a.shape != (k,):
        raise MultiRobotError(f"{name} must have one value per agent ({k}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise MultiRobotError(f"{name} must be finite, got {a.tolist()}")
    return a


# ------------------------------------------------------------------- skew matrix
def joint_skew(space: ConfigurationSpace, M=None) -> np.ndarray:
    """The validated skew-symmetric M of the joint field in R^{km} (18)–(21).

    * ``M=None``: the block-diagonal of 90° rotations (:func:`default_skew`)
      for even km (for m = 2 this is every agent's own 90° rotation, so the
      two agents of a pair circle around their midpoint); odd km has no
      invertible skew matrix, so M is then required.
    * an (m, m) skew matrix: used for every agent (block-diagonal), e.g. the
      paper's (21), rotation about z, for drones.
    * a (km, km) skew matrix: used as is.
    """
    n, m = space.n, space.m
    if M is None:
        try:
            return default_skew(n)
        except ParameterError as exc:
            raise MultiRobotError(
                f"M is required for odd km = {space.k}·{m} = {n} (no invertible skew matrix "
                f"exists); give an ({m}, {m}) per-agent or ({n}, {n}) joint skew matrix"
            ) from exc
    try:
        A = np.array(M, dtype=float)
    except (TypeError, ValueError):
        raise MultiRobotError(f"M must be a matrix of numbers, got {M!r}") from None
    if A.shape == (m, m) and n != m:
        A = np.kron(np.eye(space.k), A)
    if A.shape != (n, n):
        raise MultiRobotError(f"M must be ({m}, {m}) or ({n}, {n}), got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise MultiRobotError("M must be finite")
    if np.max(np.abs(A + A.T)) > 1e-9 * max(1.0, float(np.max(np.abs(A)))):
        raise MultiRobotError("M must be skew-symmetric (M = -M^T) (19)")
    if not np.any(A):
        raise MultiRobotError("M must not be the zero matrix")
    return A


# ----------------------------------------------------------------- forbidden sets
class ForbiddenSet(Protocol):
    """An affine subspace of R^{km} = {x : A x = b}."""

    def constraint(self, space: ConfigurationSpace) -> tuple[np.ndarray, np.ndarray]: ...
    def nearest(self, space: ConfigurationSpace, p) -> np.ndarray: ...
    def distance(self, space: ConfigurationSpace, p) -> float: ...
    def directions(self, space: ConfigurationSpace) -> np.ndarray: ...


def coincidence_members(k: int, include_higher_order: bool = False) -> np.ndarray:
    """Membership (S, k) of the coincidence sets: the pairs, then (optionally) larger sets.

    S = k(k−1)/2, or 2^k − k − 1 with ``include_higher_order``.
    """
    sizes = range(2, k + 1) if include_higher_order else (2,)
    rows = [c for size in sizes for c in itertools.combinations(range(k), size)]
    members = np.zeros((len(rows), k), dtype=bool)
    for r, c in enumerate(rows):
        members[r, list(c)] = True
    return members


@dataclass(frozen=True)
class AgentCoincidence:
    """O_S = {p : p_i = p_j ∀ i, j ∈ S}: the agents of S in one place (|S| ≥ 2).

    Nearest point: every p_i, i ∈ S, replaced by their centroid c_S;
    dist² = Σ_{i∈S} ‖p_i − c_S‖² (= ‖p_i − p_j‖²/2 for a pair). Directions
    inside the set along which samples are placed: the common motion of S,
    (1/√|S|)·Σ_{i∈S} e_a^{(i)} for each workspace axis a.
    """

    agents: tuple[int, ...]

    def __post_init__(self) -> None:
        agents = tuple(sorted({int(a) for a in self.agents}))
        if len(agents) < 2:
            raise MultiRobotError(f"a coincidence set needs >= 2 distinct agents, got {agents}")
        object.__setattr__(self, "agents", agents)

    def _check(self, space: ConfigurationSpace) -> None:
        if self.agents[-1] >= space.k or self.agents[0] < 0:
            raise MultiRobotError(f"agents {self.agents} out of range for k={space.k}")

    def constraint(self, space):
        self._check(space)
        rows = []
        first = self.agents[0]
        for j in self.agents[1:]:
            for a in range(space.m):
                r = np.zeros(space.n)
                r[first * space.m + a] = 1.0
                r[j * space.m + a] = -1.0
                rows.append(r)
        return np.array(rows), np.zeros(len(rows))

    def nearest(self, space, p):
        self._check(space)
        P = space.unstack(p).copy()
        idx = list(self.agents)
        P[idx] = P[idx].mean(axis=0)
        return space.stack(P)

    def distance(self, space, p):
        self._check(space)
        P = space.unstack(p)[list(self.agents)]
        return float(np.sqrt(np.sum((P - P.mean(axis=0)) ** 2)))

    def directions(self, space):
        self._check(space)
        U = np.zeros((space.m, space.n))
        for a in range(space.m):
            for i in self.agents:
                U[a, i * space.m + a] = 1.0
        return U / math.sqrt(len(self.agents))


@dataclass(frozen=True)
class WorkspaceWall:
    """A flat workspace boundary through ``point`` with ``normal`` pointing into the allowed side.

    For agent i it is the configuration subspace {p : n̂·(p_i − point) = δ},
    where δ = ``clearance`` − λ shifts the set so that keeping p at least λ
    from it keeps the centre of agent i at least ``clearance`` inside the
    wall (``clearance=None``: δ = 0, the set is the wall itself and the
    clearance is λ). ``signed_distance`` is measured to the wall itself.
    """

    point: tuple[float, ...]
    normal: tuple[float, ...]
    clearance: float | None = None

    def __post_init__(self) -> None:
        pt = np.asarray(self.point, dtype=float).ravel()
        nv = np.asarray(self.normal, dtype=float).ravel()
        if pt.shape != nv.shape or pt.shape[0] not in WORKSPACE_DIMENSIONS:
            raise MultiRobotError(
                f"wall point and normal must both have 2 or 3 coordinates, got {pt.shape}, "
                f"{nv.shape}"
            )
        if not (np.all(np.isfinite(pt)) and np.all(np.isfinite(nv))):
            raise MultiRobotError("wall point and normal must be finite")
        norm = float(np.linalg.norm(nv))
        if norm < 1e-12:
            raise MultiRobotError("wall normal must be non-zero")
        object.__setattr__(self, "point", tuple(pt.tolist()))
        object.__setattr__(self, "normal", tuple((nv / norm).tolist()))
        if self.clearance is not None:
            object.__setattr__(self, "clearance", _positive_finite("clearance", self.clearance))

    @property
    def m(self) -> int:
        return len(self.normal)

    def shift(self, lam: float) -> float:
        """δ = clearance − λ (0 without a clearance): where the forbidden set sits."""
        return 0.0 if self.clearance is None else self.clearance - lam

    def signed_distance(self, x) -> np.ndarray:
        """n̂·(x − point) for workspace points x (..., m): > 0 on the allowed side."""
        return (np.asarray(x, dtype=float) - np.asarray(self.point)) @ np.asarray(self.normal)

    def tangents(self) -> np.ndarray:
        """Orthonormal (m−1, m) basis of the wall plane."""
        nv = np.asarray(self.normal)
        # The last m−1 left singular vectors of n̂ span its orthogonal complement.
        U, _, _ = np.linalg.svd(nv.reshape(-1, 1))
        return U[:, 1:].T

    def for_agent(self, agent: int, lam: float = 0.0) -> AgentWall:
        """The configuration-space subspace of this wall for one agent."""
        return AgentWall(self, int(agent), float(lam))


@dataclass(frozen=True)
class AgentWall:
    """{p : n̂·(p_i − point) = δ} ⊂ R^{km}: a wall lifted to configuration space for agent i."""

    wall: WorkspaceWall
    agent: int
    lam: float = 0.0

    def _offset(self) -> float:
        return float(np.dot(self.wall.normal, self.wall.point)) + self.wall.shift(self.lam)

    def _check(self, space):
        if not 0 <= self.agent < space.k or self.wall.m != space.m:
            raise MultiRobotError(
                f"wall for agent {self.agent} (m={self.wall.m}) does not fit {space!r}"
            )

    def constraint(self, space):
        self._check(space)
        A = np.zeros((1, space.n))
        A[0, space.block(self.agent)] = self.wall.normal
        return A, np.array([self._offset()])

    def nearest(self, space, p):
        self._check(space)
        q = np.array(p, dtype=float)
        b = space.block(self.agent)
        nv = np.asarray(self.wall.normal)
        q[b] = q[b] - (nv @ q[b] - self._offset()) * nv
        return q

    def distance(self, space, p):
        self._check(space)
        x = np.asarray(p, dtype=float)[space.block(self.agent)]
        return float(abs(np.dot(self.wall.normal, x) - self._offset()))

    def directions(self, space):
        self._check(space)
        U = np.zeros((space.m - 1, space.n))
        U[:, space.block(self.agent)] = self.wall.tangents()
        return U


def box_walls(lower, upper, clearance: float | None = None) -> list[WorkspaceWall]:
    """The 2m walls of an axis-aligned box workspace [lower, upper] (normals inward)."""
    lo = np.asarray(lower, dtype=float).ravel()
    hi = np.asarray(upper, dtype=float).ravel()
    if lo.shape != hi.shape or lo.shape[0] not in WORKSPACE_DIMENSIONS:
        raise MultiRobotError(
            f"box corners must have 2 or 3 coordinates, got {lo.shape}, {hi.shape}"
        )
    if not np.all(hi > lo):
        raise MultiRobotError(f"box upper {hi.tolist()} must exceed lower {lo.tolist()}")
    walls = []
    for a in range(lo.shape[0]):
        e = np.zeros(lo.shape[0])
        e[a] = 1.0
        walls.append(WorkspaceWall(tuple(lo), tuple(e), clearance))
        walls.append(WorkspaceWall(tuple(hi), tuple(-e), clearance))
    return walls


def wall_distances(positions, walls: Sequence[WorkspaceWall]) -> np.ndarray:
    """Signed distance of every agent to every wall: (..., k, m) → (..., k, W)."""
    P = np.asarray(positions, dtype=float)
    if not walls:
        return np.zeros(P.shape[:-1] + (0,))
    return np.stack([w.signed_distance(P) for w in walls], axis=-1)


@dataclass(frozen=True)
class LiftedObstacle:
    """A workspace obstacle lifted to configuration space for some agents.

    ``source`` is either an array of static workspace points (N, m) or an
    object with ``sample(t) -> (points (N, m), velocities (N, m))`` such as
    :class:`flightvf.geometry.Obstacle`. Each point o becomes the subspace
    {p : p_i = o} for every agent i in ``agents`` (default: all), whose
    nearest point replaces p_i by o; it moves with velocity ȯ in block i.
    """

    source: object
    agents: tuple[int, ...] | None = None

    def sample(self, t: float, m: int) -> tuple[np.ndarray, np.ndarray]:
        if hasattr(self.source, "sample"):
            pts, vel = self.source.sample(t)  # type: ignore[attr-defined]
            pts = np.asarray(pts, dtype=float)
            vel = np.asarray(vel, dtype=float)
        else:
            pts = np.asarray(self.source, dtype=float)
            vel = np.zeros_like(pts)
        if pts.ndim != 2 or pts.shape[1] != m or vel.shape != pts.shape or pts.shape[0] == 0:
            raise MultiRobotError(
                f"obstacle points and velocities must be (N >= 1, {m}), got {pts.shape}, "
                f"{vel.shape}"
            )
        return pts, vel


@dataclass(frozen=True)
class AgentAtPoint:
    """{p : p_i = o} ⊂ R^{km}: one workspace point o lifted for agent i.

    Nearest point: p with p_i replaced by o; dist = ‖p_i − o‖ (the workspace
    distance). No samples are placed along the set: the other agents' blocks
    are free in it, and moving them says nothing about agent i's clearance.
    """

    agent: int
    point: tuple[float, ...]

    def _check(self, space):
        if not 0 <= self.agent < space.k or len(self.point) != space.m:
            raise MultiRobotError(f"point for agent {self.agent} does not fit {space!r}")

    def constraint(self, space):
        self._check(space)
        A = np.zeros((space.m, space.n))
        A[:, space.block(self.agent)] = np.eye(space.m)
        return A, np.asarray(self.point, dtype=float)

    def nearest(self, space, p):
        self._check(space)
        q = np.array(p, dtype=float)
        q[space.block(self.agent)] = self.point
        return q

    def distance(self, space, p):
        self._check(space)
        x = np.asarray(p, dtype=float)[space.block(self.agent)]
        return float(np.linalg.norm(x - np.asarray(self.point)))

    def directions(self, space):
        self._check(space)
        return np.zeros((0, space.n))


# ------------------------------------------------------------------------ system
class MultiRobotSystem:
    """Everything one joint field needs: space, joint curve, ρ, gains and forbidden sets.

    Parameters
    ----------
    curve : JointCurve (its ``space`` fixes k and m; n = k·m)
    rho : physical separation between agent centres (e.g. robot diameter plus
        margin); λ = ρ/√2 overrides ``params.lam``.
    params : FieldParams gains (B_in, B_in0 are in configuration-space units,
        m² of half-squared distance); ``params.lam`` is ignored.
    walls : workspace walls, applied to every agent.
    obstacles : LiftedObstacle (or raw sources) lifted for the agents.
    M : joint skew matrix choice, see :func:`joint_skew` (default: ``params.M``).
    include_higher_order : also the |S| ≥ 3 coincidence sets (2^k − k − 1 in all).
    rings, spacing : samples around each nearest point at ±r·spacing, r = 1..rings,
        along each direction inside the set (spacing default λ; rings = 0: the
        nearest point only).
    """

    def __init__(
        self,
        curve: Curve,
        rho: float,
        params: FieldParams | None = None,
        *,
        walls: Sequence[WorkspaceWall] = (),
        obstacles: Sequence[LiftedObstacle | object] = (),
        M=None,
        include_higher_order: bool = False,
        rings: int = 1,
        spacing: float | None = None,
    ):
        space = getattr(curve, "space", None)
        if not isinstance(space, ConfigurationSpace):
            raise MultiRobotError(
                "curve must be a JointCurve (it fixes k and m); build one with "
                "JointCurve(curves) or JointCurve.shared(curve, k)"
            )
        self.space = space
        self.curve = curve
        self.lam = rho_to_lambda(rho)
        self.rho = float(rho)
        base = params if params is not None else FieldParams()
        if not isinstance(base, FieldParams):
            raise MultiRobotError(f"params must be a FieldParams, got {type(base).__name__}")
        self.M = joint_skew(space, base.M if M is None else M)
        self.params = base.replace(lam=self.lam, M=self.M)
        self.walls = tuple(walls)
        for w in self.walls:
            if not isinstance(w, WorkspaceWall) or w.m != space.m:
                raise MultiRobotError(f"walls must be {space.m}-D WorkspaceWall, got {w!r}")
        self.obstacles = tuple(
            o if isinstance(o, LiftedObstacle) else LiftedObstacle(o) for o in obstacles
        )
        for o in self.obstacles:
            if o.agents is not None and any(not 0 <= a < space.k for a in o.agents):
                raise MultiRobotError(f"obstacle agents {o.agents} out of range for k={space.k}")
        self.members = coincidence_members(space.k, include_higher_order)
        if self.members.shape[0] == 0 and not self.walls and not self.obstacles:
            raise MultiRobotError("no forbidden set: k = 1 needs walls or obstacles")
        self.rings = _count("rings", rings, 0)
        self.spacing = self.lam if spacing is None else _positive_finite("spacing", spacing)
        self._ring_steps = self.spacing * np.arange(1, self.rings + 1)
        self._wall_arrays = self._walls_as_arrays()

    def _walls_as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit normals (W, m), offsets b of the shifted planes n̂·x = b (W,), samples (W, Q, m)."""
        m = self.space.m
        if not self.walls:
            return np.zeros((0, m)), np.zeros(0), np.zeros((0, 0, m))
        N = np.array([w.normal for w in self.walls])
        offset = np.array(
            [float(np.dot(w.normal, w.point)) + w.shift(self.lam) for w in self.walls]
        )
        coef = np.stack([self._offsets(m - 1) @ w.tangents() for w in self.walls])
        return N, offset, coef

    # -- the sets as objects (for inspection and tests) --------------------------
    def forbidden_sets(self, t: float = 0.0) -> list:
        """Every forbidden subspace at time t (objects with nearest, distance, directions).

        Same order as the points of :meth:`forbidden_points`.
        """
        k, m = self.space.k, self.space.m
        sets: list = [AgentCoincidence(tuple(np.flatnonzero(row))) for row in self.members]
        sets += [w.for_agent(i, self.lam) for w in self.walls for i in range(k)]
        for o in self.obstacles:
            pts, _ = o.sample(t, m)
            agents = range(k) if o.agents is None else o.agents
            sets += [AgentAtPoint(i, tuple(x)) for i in agents for x in pts.tolist()]
        return sets

    # -- sampled points ----------------------------------------------------------
    def _offsets(self, d: int) -> np.ndarray:
        """Coefficients (Q, d) of the samples ±r·spacing along each of d directions."""
        if self.rings == 0 or d == 0:
            return np.zeros((0, d))
        eye = np.eye(d)
        rows = [sgn * r * eye for r in self._ring_steps for sgn in (1.0, -1.0)]
        return np.concatenate(rows, axis=0)

    def coincidence_points(self, p) -> np.ndarray:
        """Nearest points of every coincidence set and the samples around them (N, km)."""
        sp = self.space
        P = sp.unstack(p)
        mem = self.members
        if mem.shape[0] == 0:
            return np.zeros((0, sp.n))
        sizes = mem.sum(axis=1)
        C = (mem @ P) / sizes[:, None]
        near = np.where(mem[:, :, None], C[:, None, :], P[None])  # (S, k, m)
        coef = self._offsets(sp.m)  # (Q, m): workspace shift of every member agent
        shifts = mem[:, None, :, None] * (
            coef[None, :, None, :] / np.sqrt(sizes)[:, None, None, None]
        )
        pts = np.concatenate([near[:, None], near[:, None] + shifts], axis=1)
        return pts.reshape(-1, sp.n)

    def wall_points(self, p) -> np.ndarray:
        """Nearest points of every (wall, agent) set and the samples around them (N, km)."""
        sp = self.space
        if not self.walls:
            return np.zeros((0, sp.n))
        P = sp.unstack(p)
        N, offset, coef = self._wall_arrays
        # Every agent projected on every (shifted) wall plane: (W, k, m).
        proj = P[None] - ((P @ N.T).T - offset[:, None])[:, :, None] * N[:, None, :]
        local = np.concatenate([proj[:, :, None], proj[:, :, None] + coef[:, None]], axis=2)
        W, k, Q1 = local.shape[:3]
        base = np.broadcast_to(P, (W, k, Q1, k, sp.m)).copy()
        idx = np.arange(k)
        base[:, idx, :, idx, :] = local.transpose(1, 0, 2, 3)
        return base.reshape(-1, sp.n)

    def obstacle_points(self, p, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Lifted obstacle points and their velocities (N, km)."""
        sp = self.space
        P = sp.unstack(p)
        pts_out, vel_out = [], []
        for o in self.obstacles:
            pts, vel = o.sample(t, sp.m)
            agents = range(sp.k) if o.agents is None else o.agents
            for i in agents:
                lifted = np.broadcast_to(P, (pts.shape[0], sp.k, sp.m)).copy()
                lifted[:, i] = pts
                v = np.zeros((pts.shape[0], sp.k, sp.m))
                v[:, i] = vel
                pts_out.append(lifted.reshape(-1, sp.n))
                vel_out.append(v.reshape(-1, sp.n))
        if not pts_out:
            return np.zeros((0, sp.n)), np.zeros((0, sp.n))
        return np.concatenate(pts_out), np.concatenate(vel_out)

    def forbidden_points(self, p, t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """All points o_i and velocities ȯ_i (N, km) of the forbidden set around p.

        Coincidence sets and walls do not move in configuration space
        (velocity 0); lifted obstacles move with their workspace velocity.
        """
        p = self._config(p)
        coinc = self.coincidence_points(p)
        walls = self.wall_points(p)
        obs, obs_v = self.obstacle_points(p, t)
        points = np.concatenate([coinc, walls, obs], axis=0)
        velocities = np.concatenate([np.zeros_like(coinc), np.zeros_like(walls), obs_v], axis=0)
        return points, velocities

    # -- the field ------------------------------------------------------------
    def _config(self, p) -> np.ndarray:
        x = np.asarray(p, dtype=float)
        if x.shape == (self.space.k, self.space.m):
            x = self.space.stack(x)
        if x.shape != (self.space.n,):
            raise MultiRobotError(
                f"configuration must be ({self.space.n},) or positions "
                f"({self.space.k}, {self.space.m}), got shape {x.shape}"
            )
        if not np.all(np.isfinite(x)):
            raise MultiRobotError("positions must be finite")
        return x

    def joint_field(self, p, t: float, *, s_prev=None, terms: bool = False):
        """F(p, t) ∈ R^{km} of the safe field (32) for the configuration p."""
        x = self._config(p)
        points, velocities = self.forbidden_points(x, t)
        return safe_field(
            x, t, self.curve, points, velocities, self.params, s_prev=s_prev, terms=terms
        )

    def velocities(self, positions, t: float, *, s_prev=None) -> np.ndarray:
        """Per-agent velocity setpoints (k, m) from the one joint field."""
        F = self.joint_field(positions, t, s_prev=s_prev)
        return self.space.unstack(F)

    def rhs(self, t: float, p) -> np.ndarray:
        """f(t, p) = F(p, t) for :func:`flightvf.runner.integrate` (single integrator)."""
        return self.joint_field(p, t)

    def barrier(self, p, t: float = 0.0) -> float:
        """The joint barrier B = D^h − λ²/2 (13) at configuration p (≥ 0 ⇒ every pair ≥ ρ)."""
        x = self._config(p)
        points, velocities = self.forbidden_points(x, t)
        return float(smooth_distance(x, points, self.params.h, velocities).D_h) - 0.5 * self.lam**2

    def check_start(self, positions, t: float = 0.0) -> None:
        """Raise unless the start is safe: pairs > ρ, walls beyond their clearance, B ≥ 0.

        Theorem 1 keeps B ≥ 0 only if it holds at the start; D^h ≤ D_O, so a
        start with every pair just over ρ may still have B < 0.
        """
        P = self.space.unstack(self._config(positions))
        for (i, j), d in zip(self.space.pairs, pairwise_distances(P)):
            if d <= self.rho:
                raise MultiRobotError(
                    f"start unsafe: agents {i} and {j} are {d:.4g} apart, need > rho={self.rho}"
                )
        for w in self.walls:
            need = self.lam + w.shift(self.lam)
            for i, d in enumerate(w.signed_distance(P)):
                if d <= need:
                    raise MultiRobotError(
                        f"start unsafe: agent {i} is {d:.4g} from wall {w.point}/{w.normal}, "
                        f"need > {need:.4g}"
                    )
        B = self.barrier(P, t)
        if B < 0.0:
            raise MultiRobotError(
                f"start unsafe: joint barrier B = {B:.3g} < 0 (agents too close for the smooth "
                f"distance; spread them further than rho={self.rho})"
            )


def multi_robot_field(positions, t: float, system: MultiRobotSystem, *, s_prev=None):
    """Per-agent velocities (k, m) of the centralised joint safe field at time t."""
    return system.velocities(positions, t, s_prev=s_prev)
