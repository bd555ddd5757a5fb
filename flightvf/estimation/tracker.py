"""``ObstacleTracker``: obstacle measurements in, points and velocities for the field out.

The safe field needs the obstacle points o_i(t) and their velocities ȯ_i(t)
(the ∂D^h/∂t feed-forward, spec §2, and Ψ_T, spec §3). Sensors give noisy,
late, sometimes missing or wrong positions. The tracker keeps one track per
obstacle id:

- point ids (``update_points``): a Kalman filter per point, CV or CA, batched
  (``BatchedPointTracks``, vectorised, isotropic noise) or one filterpy
  ``KalmanFilter`` each (``PointTracks``, any R);
- rigid-body ids (``update_pose``): a ``RigidBodyTrack`` (pose + twist); the
  body's registered surface points come out with velocities v + ω × r.

Life cycle. A track starts at its first measurement with the position known
to the sensor noise and the velocity to a large prior (``sigma_v0``). Between
measurements it coasts: ``estimate(t)`` extrapolates every track to the asked
time and its covariance grows with the silence. A track silent for more than
``max_silence`` seconds is dropped, counted in ``stats["dropped"]`` and listed
in ``dropped`` (id -> time); ``track_ages(t)`` and ``ObstacleEstimate.ages``
tell the caller how old every track's information is, so a stale track never
vanishes unnoticed. A later measurement of a dropped id re-acquires it.

Robustness. Every measurement is checked before it can touch a track and,
when refused, counted by reason in ``stats`` and logged in ``rejections``:

- ``non_finite``: NaN/inf in the position or quaternion;
- ``non_finite_time``: NaN/inf timestamp;
- ``out_of_range``: a coordinate beyond ``max_abs_position`` (garbage that is
  finite, e.g. 1e300, would overflow the filter's arithmetic), or a quaternion
  whose norm is not in (1e-6, 1e6) (a zero quaternion is no rotation);
- ``out_of_order``: older than the track's last accepted measurement;
- ``duplicate_timestamp``: same time as the last accepted one (or a second
  measurement of one id in one call);
- ``gated``: squared Mahalanobis distance of the innovation beyond the χ²
  quantile ``gate_probability`` (an outlier). After ``max_rejections``
  gated measurements in a row the track is restarted at the latest one
  (``stats["restarted"]``): a track that lost its target must not refuse it
  forever.
- ``speed_gated``: the update would make the track faster than ``max_speed``
  (a body: any of its surface points, v + ω × r). A young track's gate is wide
  (its velocity prior is ``sigma_v0``), and one outlier on its second
  measurement would become its velocity: 0.3 m in 20 ms made a 14.7 m/s point,
  whose vehicle margin (L4) displaces every other point by metres. No obstacle
  the vehicle can escape moves faster than the vehicle (Assumption 3), so such a
  track is a wrong measurement; the refusal counts towards ``max_rejections``
  like a gated one.

A refused measurement changes nothing in any track.

Ids of bodies and points live in separate name spaces; bodies appear in
``track_ages`` as ``("body", body_id)`` and their surface points in
``ObstacleEstimate.ids`` as ``(body_id, index)``.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from . import rotations as so
from .batch import BatchedPointTracks
from .models import KinematicModel
from .point_tracks import PointTracks
from .rigid_body import RigidBodyTrack

NON_FINITE = "non_finite"
NON_FINITE_TIME = "non_finite_time"
OUT_OF_ORDER = "out_of_order"
DUPLICATE = "duplicate_timestamp"
GATED = "gated"
OUT_OF_RANGE = "out_of_range"
SPEED_GATED = "speed_gated"
REASONS = (
    NON_FINITE,
    NON_FINITE_TIME,
    OUT_OF_RANGE,
    OUT_OF_ORDER,
    DUPLICATE,
    GATED,
    SPEED_GATED,
)


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters, validated here (``ValueError`` names the field).

    dimension: n (2 or 3). model: ``"cv"`` or ``"ca"``.
    q: white-noise spectral density of the point model, m²/s³ (CV acceleration)
       or m²/s⁵ (CA jerk); ``models.tune_q`` picks it from the expected manoeuvre.
    sigma: position noise std of the sensor, m (isotropic); R: full (n, n) sensor
       covariance instead (then ``batched`` must be False).
    sigma_v0, sigma_a0: prior std of the unknown velocity (m/s) and acceleration
       (m/s², CA) of a new track. gate_probability: χ² gate quantile.
    max_rejections: gated measurements in a row before a track restarts.
    max_silence: seconds without an accepted measurement before a track is dropped.
    body_q: white-noise acceleration density of body translation (None: q).
    q_omega: white-noise angular acceleration density, rad²/s³.
    sigma_theta: orientation noise std, rad. sigma_omega0: prior std of ω, rad/s.
    bodies: body id -> surface points in the body frame (N, n).
    max_abs_position: coordinates beyond this (m) are refused as ``out_of_range``.
    max_speed: no track may be faster (m/s; inf: no limit), see ``speed_gated``.
    """

    dimension: int = 3
    model: str = "cv"
    q: float = 1.0
    sigma: float = 0.01
    R: np.ndarray | None = None
    sigma_v0: float = 5.0
    sigma_a0: float = 10.0
    gate_probability: float = 0.9999
    max_rejections: int = 5
    max_silence: float = 1.0
    batched: bool = True
    body_q: float | None = None
    q_omega: float = 1.0
    sigma_theta: float = 0.01
    sigma_omega0: float = 5.0
    bodies: Mapping[Hashable, np.ndarray] = field(default_factory=dict)
    max_abs_position: float = 1e6
    max_speed: float = float("inf")

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not (np.isscalar(v) and np.isfinite(v) and v > 0):
                raise ValueError(f"TrackerConfig.{name} must be a finite number > 0, got {v!r}")

        if self.dimension not in (2, 3):
            raise ValueError(f"TrackerConfig.dimension must be 2 or 3, got {self.dimension!r}")
        KinematicModel.named(self.model, 1.0)
        for name in (
            "q",
            "sigma",
            "sigma_v0",
            "sigma_a0",
            "max_silence",
            "q_omega",
            "sigma_theta",
            "sigma_omega0",
            "max_abs_position",
        ):
            positive(name)
        if self.body_q is not None:
            positive("body_q")
        if isinstance(self.max_speed, bool) or not (
            np.isscalar(self.max_speed) and self.max_speed > 0
        ):
            raise ValueError(
                f"TrackerConfig.max_speed must be a number > 0 (inf: no limit), "
                f"got {self.max_speed!r}"
            )
        if not 0.0 < self.gate_probability <= 1.0:
            raise ValueError(
                f"TrackerConfig.gate_probability must be in (0, 1], got {self.gate_probability}"
            )
        if not (isinstance(self.max_rejections, int) and self.max_rejections >= 1):
            raise ValueError(
                f"TrackerConfig.max_rejections must be an int >= 1, got {self.max_rejections!r}"
            )
        if self.R is not None:
            R = np.asarray(self.R, dtype=float)
            n = self.dimension
            if R.shape != (n, n) or not np.all(np.isfinite(R)) or not np.allclose(R, R.T):
                raise ValueError(f"TrackerConfig.R must be a finite symmetric ({n}, {n}) matrix")
            if np.linalg.eigvalsh(R).min() <= 0:
                raise ValueError("TrackerConfig.R must be positive definite")
            if self.batched:
                raise ValueError("TrackerConfig.R (anisotropic noise) needs batched=False")
        for body_id, pts in self.bodies.items():
            a = np.asarray(pts, dtype=float)
            if a.ndim != 2 or a.shape[1] != self.dimension or not np.all(np.isfinite(a)):
                raise ValueError(
                    f"TrackerConfig.bodies[{body_id!r}] must be finite (N, {self.dimension})"
                )

    def gate(self, dof: int) -> float:
        """χ² threshold on the squared Mahalanobis distance for ``dof`` degrees of freedom."""
        return (
            float("inf")
            if self.gate_probability >= 1.0
            else float(chi2.ppf(self.gate_probability, dof))
        )


@dataclass
class ObstacleEstimate:
    """Obstacle points and velocities at time ``t``, for the field.

    points, velocities: (N, n); cov: (N, 2n, 2n) covariance of [point, velocity]
    (None when asked for ``with_cov=False`` or ``"position"``);
    pos_cov: (N, n, n), the position block alone, C-contiguous, when asked for
    ``with_cov="position"`` (``position_cov`` reads either);
    ages: (N,) seconds since the producing track's last accepted measurement;
    ids: the point id (or (body_id, index)) of each row; t: the time asked for.
    """

    points: np.ndarray
    velocities: np.ndarray
    cov: np.ndarray | None
    ages: np.ndarray
    ids: list = field(default_factory=list)
    t: float = float("nan")
    pos_cov: np.ndarray | None = None

    @property
    def position_cov(self) -> np.ndarray:
        if self.pos_cov is not None:
            return self.pos_cov
        n = self.points.shape[1]
        return self.cov[:, :n, :n]

    @property
    def velocity_cov(self) -> np.ndarray:
        n = self.points.shape[1]
        return self.cov[:, n:, n:]


@dataclass
class Rejection:
    t: float
    id: Hashable
    reason: str


@dataclass
class UpdateReport:
    """What one ``update_*`` call did: accepted count and refused (id, reason) pairs."""

    accepted: int = 0
    rejected: list[tuple[Hashable, str]] = field(default_factory=list)
    created: list[Hashable] = field(default_factory=list)
    restarted: list[Hashable] = field(default_factory=list)


class ObstacleTracker:
    """Tracks of obstacle points and rigid bodies; see the module docstring."""

    def __init__(self, config: TrackerConfig | None = None, **overrides) -> None:
        if config is None:
            config = TrackerConfig(**overrides)
        elif overrides:
            raise TypeError("give a TrackerConfig or keyword overrides, not both")
        self.config = config
        c = config
        n = c.dimension
        self.n = n
        model = KinematicModel.named(c.model, c.q)
        if c.batched:
            self.points = BatchedPointTracks(
                n, model, c.sigma, c.sigma_v0, c.sigma_a0, c.gate(n), c.max_rejections,
                c.max_speed,
            )  # fmt: skip
        else:
            R = c.sigma**2 * np.eye(n) if c.R is None else np.asarray(c.R, dtype=float)
            self.points = PointTracks(
                n, model, R, c.sigma_v0, c.sigma_a0, c.gate(n), c.max_rejections, c.max_speed
            )
        self.body_model = KinematicModel.named(c.model, c.q if c.body_q is None else c.body_q)
        self.body_points: dict[Hashable, np.ndarray] = {
            k: np.asarray(v, dtype=float) for k, v in c.bodies.items()
        }
        self.bodies: dict[Hashable, RigidBodyTrack] = {}
        self._body_gate = c.gate(n + so.tangent_dim(n))
        self._stats: Counter = Counter()
        self.rejections: deque[Rejection] = deque(maxlen=1000)
        self.dropped: dict[Hashable, float] = {}
        self._body_row_ids: dict[tuple, list] = {}

    # --- bookkeeping --------------------------------------------------------------------
    @property
    def stats(self) -> dict[str, int]:
        """Counts: accepted, created, reacquired, restarted, dropped and one per reason."""
        out = {k: 0 for k in ("accepted", "created", "reacquired", "restarted", "dropped")}
        out.update({r: 0 for r in REASONS})
        out.update(self._stats)
        return out

    def _reject(self, t: float, ids: Sequence[Hashable], reason: str, report: UpdateReport) -> None:
        self._stats[reason] += len(ids)
        for i in ids:
            self.rejections.append(Rejection(t, i, reason))
            report.rejected.append((i, reason))

    def _created(self, key: Hashable, report: UpdateReport) -> None:
        self._stats["created"] += 1
        if self.dropped.pop(key, None) is not None:
            self._stats["reacquired"] += 1
        report.created.append(key)

    def register_body(self, body_id: Hashable, body_points: np.ndarray) -> None:
        """Surface points (N, n) of a body in its own frame (o = c + R r)."""
        a = np.asarray(body_points, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.n or not np.all(np.isfinite(a)):
            raise ValueError(f"body_points must be finite (N, {self.n}), got shape {a.shape}")
        self.body_points[body_id] = a
        if body_id in self.bodies:
            self.bodies[body_id].body_points = a

    def prune(self, t: float) -> list[Hashable]:
        """Drop tracks silent for more than ``max_silence`` at ``t``; returns their keys."""
        limit = self.config.max_silence
        if not self.bodies and not (len(self.points) and t - self.points.oldest() > limit):
            return []  # nothing due: the commander's every tick, in as few steps as may be
        gone: list[Hashable] = []
        if len(self.points):
            # t − (the oldest time) is the largest silence exactly (rounding is monotone):
            # the per-track test only when a track is due
            if t - self.points.oldest() > limit:
                old = (t - self.points.times()) > limit
                gone_points = [i for i, o in zip(self.points.ids, old) if o]
                self.points.remove(gone_points)
                gone.extend(gone_points)
        for b in [b for b, tr in self.bodies.items() if t - tr.t > limit]:
            del self.bodies[b]
            gone.append(("body", b))
        for k in gone:
            self.dropped[k] = float(t)
        self._stats["dropped"] += len(gone)
        return gone

    def track_ages(self, t: float) -> dict[Hashable, float]:
        """Seconds since each live track's last accepted measurement (bodies as ("body", id))."""
        ages: dict[Hashable, float] = {}
        if len(self.points):
            ages.update(zip(self.points.ids, (t - self.points.times()).tolist()))
        ages.update({("body", b): t - tr.t for b, tr in self.bodies.items()})
        return ages

    # --- measurements -------------------------------------------------------------------
    def update_points(
        self, t: float, ids: Sequence[Hashable], positions: np.ndarray
    ) -> UpdateReport:
        """Positions (M, n) of points ``ids`` measured at time ``t``."""
        ids = list(ids.tolist() if isinstance(ids, np.ndarray) else ids)
        z = np.asarray(positions, dtype=float)
        if z.size == 0 and not ids:
            z = z.reshape(0, self.n)
        if z.ndim != 2 or z.shape != (len(ids), self.n):
            raise ValueError(
                f"positions must have shape ({len(ids)}, {self.n}) for {len(ids)} ids, "
                f"got {z.shape}"
            )
        report = UpdateReport()
        t = float(t)
        if not np.isfinite(t):
            self._reject(t, ids, NON_FINITE_TIME, report)
            return report
        self.prune(t)
        if self._routine(t, ids, z):
            self._update_tracked(t, ids, z, report)
            return report

        finite = np.isfinite(z).all(axis=1)
        keep = finite.copy()
        if not finite.all():
            self._reject(t, [i for i, f in zip(ids, finite) if not f], NON_FINITE, report)
        with np.errstate(invalid="ignore"):
            far = finite & (np.abs(z) > self.config.max_abs_position).any(axis=1)
        if far.any():
            keep &= ~far
            self._reject(t, [i for i, f in zip(ids, far) if f], OUT_OF_RANGE, report)
        if len(set(ids)) != len(ids):
            seen: set = set()
            dup = []
            for j, i in enumerate(ids):
                if not keep[j]:
                    continue
                if i in seen:
                    keep[j] = False
                    dup.append(i)
                seen.add(i)
            self._reject(t, dup, DUPLICATE, report)

        known = self.points.known(ids)
        new = keep & ~known
        upd = keep & known
        if upd.any():
            uid = ids if upd.all() else [i for i, u in zip(ids, upd) if u]
            last = self.points.last_time(uid)
            late, same = last > t, last == t
            if late.any() or same.any():
                self._reject(t, [i for i, b in zip(uid, late) if b], OUT_OF_ORDER, report)
                self._reject(t, [i for i, b in zip(uid, same) if b], DUPLICATE, report)
                fresh = ~(late | same)
                upd[np.flatnonzero(upd)[~fresh]] = False
                uid = [i for i, f in zip(uid, fresh) if f]
            if uid:
                self._update_tracked(t, uid, z if upd.all() else z[upd], report)
        if new.any():
            nid = [i for i, u in zip(ids, new) if u]
            self.points.initiate(t, nid, z[new])
            for i in nid:
                self._created(i, report)
            report.accepted += len(nid)
            self._stats["accepted"] += len(nid)
        return report

    def _routine(self, t: float, ids: list, z: np.ndarray) -> bool:
        """A scan none of :meth:`update_points`' refusals before the filter can touch: every
        position finite and in range, no id twice, every id tracked and last measured
        before ``t``. One reduction each, where the masks of the general path cost a
        scan of 390 points ~50 us in small numpy calls."""
        pts = self.points
        if not ids or type(pts) is not BatchedPointTracks:
            return False
        if not float(np.abs(z).max()) <= self.config.max_abs_position:  # NaN: not routine
            return False
        if len(set(ids)) != len(ids):
            return False
        rows = pts.lookup(ids)
        return bool(rows.min() >= 0) and float(pts.t[rows].max()) < t

    def _update_tracked(self, t: float, uid: list, z: np.ndarray, report: UpdateReport) -> None:
        """The filter step of tracks ``uid`` (tracked, fresh), counted into ``report``."""
        ok, restart, fast = self.points.update(t, uid, z)
        n_ok = int(ok.sum())
        report.accepted += n_ok
        self._stats["accepted"] += n_ok
        if n_ok < len(uid):
            gated = ~ok & ~fast
            self._reject(t, [i for i, g in zip(uid, gated) if g], GATED, report)
            self._reject(t, [i for i, f in zip(uid, fast) if f], SPEED_GATED, report)
        if restart.any():
            r = [i for i, s in zip(uid, restart) if s]
            self._stats["restarted"] += len(r)
            report.restarted.extend(r)

    def update_pose(
        self, t: float, body_id: Hashable, position: np.ndarray, quat_xyzw: np.ndarray
    ) -> UpdateReport:
        """Pose of body ``body_id`` at ``t``: origin ``position`` (n,), orientation
        quaternion (x, y, z, w) body -> world (in 2-D only its yaw is used)."""
        c = np.asarray(position, dtype=float)
        q = np.asarray(quat_xyzw, dtype=float)
        if c.shape != (self.n,) or q.shape != (4,):
            raise ValueError(
                f"position must be ({self.n},) and quat_xyzw (4,), got {c.shape} and {q.shape}"
            )
        report = UpdateReport()
        t = float(t)
        key = ("body", body_id)
        if not np.isfinite(t):
            self._reject(t, [key], NON_FINITE_TIME, report)
            return report
        self.prune(t)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(q))):
            self._reject(t, [key], NON_FINITE, report)
            return report
        qn = float(np.sqrt(q @ q)) if np.all(np.abs(q) < 1e150) else np.inf
        if np.any(np.abs(c) > self.config.max_abs_position) or not 1e-6 < qn < 1e6:
            self._reject(t, [key], OUT_OF_RANGE, report)
            return report
        R = so.quat_to_rotation(q, self.n)
        tr = self.bodies.get(body_id)
        if tr is None:
            cfg = self.config
            pts = self.body_points.get(body_id, np.zeros((1, self.n)))
            self.bodies[body_id] = RigidBodyTrack(
                t,
                c,
                R,
                pts,
                self.body_model,
                cfg.sigma,
                cfg.sigma_v0,
                cfg.sigma_a0,
                cfg.q_omega,
                cfg.sigma_theta,
                cfg.sigma_omega0,
            )
            self._created(key, report)
        elif t < tr.t:
            self._reject(t, [key], OUT_OF_ORDER, report)
            return report
        elif t == tr.t:
            self._reject(t, [key], DUPLICATE, report)
            return report
        elif tr.mahalanobis2(t, c, R) <= self._body_gate:
            limit = self.config.max_speed
            saved = tr.snapshot() if limit < np.inf else None
            tr.update(t, c, R)
            if saved is not None:
                if not tr.max_point_speed2() <= limit**2:
                    tr.restore(saved)
                    return self._refused(t, key, tr, SPEED_GATED, c, R, report)
        else:
            return self._refused(t, key, tr, GATED, c, R, report)
        report.accepted += 1
        self._stats["accepted"] += 1
        return report

    def _refused(
        self,
        t: float,
        key: tuple,
        tr: RigidBodyTrack,
        reason: str,
        c: np.ndarray,
        R: np.ndarray,
        report: UpdateReport,
    ) -> UpdateReport:
        """A pose refused for ``reason``; the ``max_rejections``-th in a row restarts."""
        self._reject(t, [key], reason, report)
        tr.rejections += 1
        if tr.rejections < self.config.max_rejections:
            return report
        tr.restart(t, c, R)
        self._stats["restarted"] += 1
        report.restarted.append(key)
        return report

    # --- output -------------------------------------------------------------------------
    def estimate(self, t: float, with_cov: bool | str = True) -> ObstacleEstimate:
        """Every live track's points and velocities extrapolated to ``t`` (silent tracks
        beyond ``max_silence`` are dropped first). ``with_cov=False`` skips the
        covariances (``cov`` is then None) for callers that only fly on the means;
        ``"position"`` gives only the position block (``pos_cov``, ``cov`` None), a
        quarter of the joint covariance, which is all the vehicle margin reads."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"estimate time must be finite, got {t}")
        if with_cov not in (True, False, "position"):
            raise ValueError(f"with_cov: True, False or 'position', got {with_cov!r}")
        self.prune(t)
        n = self.n
        only_pos = with_cov == "position"
        if type(self.points) is BatchedPointTracks:
            # the ages from the kernel's pass, not a copy of the times and a subtraction
            ids, pos, vel, cov, ages = self.points.estimate_ages(t, with_cov)
        else:
            ids, pos, vel, cov, t_last = self.points.estimate(t, with_cov)
            ages = t - t_last
        parts_p, parts_v, parts_c, parts_a = [pos], [vel], [cov], [ages]
        for b, tr in self.bodies.items():
            p, v, cv = tr.estimate(t, "position" if only_pos else bool(with_cov))
            parts_p.append(p)
            parts_v.append(v)
            parts_c.append(cv)
            parts_a.append(np.full(len(p), t - tr.t))
            key = (b, len(p))
            if key not in self._body_row_ids:
                self._body_row_ids[key] = [(b, j) for j in range(len(p))]
            ids.extend(self._body_row_ids[key])
        if len(parts_p) == 1:
            if only_pos:
                return ObstacleEstimate(pos, vel, None, parts_a[0], ids, t, pos_cov=cov)
            return ObstacleEstimate(pos, vel, cov, parts_a[0], ids, t)
        w = n if only_pos else 2 * n
        cov = np.concatenate(parts_c).reshape(-1, w, w) if with_cov else None
        return ObstacleEstimate(
            np.concatenate(parts_p).reshape(-1, n),
            np.concatenate(parts_v).reshape(-1, n),
            None if only_pos else cov,
            np.concatenate(parts_a),
            ids,
            t,
            pos_cov=cov if only_pos else None,
        )
