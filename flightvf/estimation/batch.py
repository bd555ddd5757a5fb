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

import math
from collections.abc import Hashable, Sequence

import numpy as np

from .models import KinematicModel

try:  # numba is a dependency; the numpy estimate remains if it cannot be imported
    import numba
except ImportError:  # pragma: no cover
    numba = None

COMPILED = numba is not None


def _joint_cov(P1: np.ndarray, n: int) -> np.ndarray:
    """(M, k, k) per-axis covariances -> (M, 2n, 2n) of [position, velocity]."""
    M = P1.shape[0]
    out = np.zeros((M, 2, n, 2, n))
    for i in range(n):
        out[:, :, i, :, i] = P1[:, :2, :2]
    return out.reshape(M, 2 * n, 2 * n)


def _transition_noise(dt, q, F, Q):
    """F1(dt) and Q1(max(dt, 0)) of the k-th order model into ``F`` and ``Q`` (k, k):
    ``KinematicModel.F1`` and ``Q1_batch``'s closed forms for one step, for the compiled
    passes (no process noise backwards in time)."""
    k = F.shape[0]
    for a in range(k):
        for b in range(k):
            F[a, b] = 0.0
        F[a, a] = 1.0
    F[0, 1] = dt
    if k == 3:
        F[1, 2] = dt
        F[0, 2] = 0.5 * dt * dt
    d = max(dt, 0.0)
    for a in range(k):
        for b in range(k):
            e = 2 * k - 1 - a - b
            fa = 2.0 if k - 1 - a == 2 else 1.0
            fb = 2.0 if k - 1 - b == 2 else 1.0
            Q[a, b] = q * (d**e / (fa * fb * e))


def _prior_cov(F, P, m, Q, A, Pp):
    """Row ``m``'s prior covariance F P[m] Fᵀ + Q into ``Pp`` (k, k), through ``A`` = F P[m]:
    numpy's order of the products, for both compiled passes."""
    k = F.shape[0]
    for a in range(k):
        for c in range(k):
            s = 0.0
            for b in range(k):
                s += F[a, b] * P[m, b, c]
            A[a, c] = s
    for a in range(k):
        for c in range(k):
            s = 0.0
            for b in range(k):
                s += A[a, b] * F[c, b]
            Pp[a, c] = s + Q[a, c]


def _estimate_rows(x, P, t_last, t, q, pos, vel, cov, ages):
    """Every track predicted to ``t``: positions and velocities (M, n) into ``pos`` and
    ``vel`` and, unless ``cov`` is empty, the joint [position, velocity] covariance
    (M, 2n, 2n) into ``cov`` (zeroed by the caller), or its position block when ``cov``
    is (M, n, n), and unless ``ages`` is empty t − t_last into it: one pass
    for what ``_predict`` and ``_joint_cov`` do in a dozen numpy calls on (M, k, k)
    stacks (the commander asks for it on every tick after new data).

    The same products in the same order as the numpy path (F x, (F P) Fᵀ + Q with
    Q of max(dt, 0)), so the numbers agree to rounding; the constant-velocity model
    (k = 2, the commander's) is written out with the products by F's 0 and 1 dropped
    (exact), the constant-acceleration one as the loops of the matrix products.
    """
    M, n, k = x.shape
    want_cov = cov.shape[0] == M
    want_ages = ages.shape[0] == M
    F = np.empty((k, k))
    Q = np.empty((k, k))
    A = np.empty((k, k))
    Pp = np.empty((k, k))
    for m in range(M):
        dt = t - t_last[m]
        if want_ages:
            ages[m] = dt
        if k == 2:
            for i in range(n):
                pos[m, i] = x[m, i, 0] + dt * x[m, i, 1]
                vel[m, i] = x[m, i, 1]
        else:
            _transition_noise(dt, q, F, Q)
            for i in range(n):
                xp0 = 0.0
                xp1 = 0.0
                for b in range(k):
                    xp0 += F[0, b] * x[m, i, b]
                    xp1 += F[1, b] * x[m, i, b]
                pos[m, i] = xp0
                vel[m, i] = xp1
        if not want_cov:
            continue
        d = max(dt, 0.0)  # no process noise backwards in time
        if k == 2:
            # KinematicModel.Q1's closed form; A = F P, Pp = A Fᵀ + Q, in scalars: the
            # commander's case, where temporaries would cost more than the arithmetic
            d2 = d * d
            q01 = q * (d2 / 2.0)
            a00 = P[m, 0, 0] + dt * P[m, 1, 0]
            a01 = P[m, 0, 1] + dt * P[m, 1, 1]
            p00 = (a00 + a01 * dt) + q * (d2 * d / 3.0)
            p01 = a01 + q01
            p10 = (P[m, 1, 0] + P[m, 1, 1] * dt) + q01
            p11 = P[m, 1, 1] + q * d
        else:
            _prior_cov(F, P, m, Q, A, Pp)
            p00, p01, p10, p11 = Pp[0, 0], Pp[0, 1], Pp[1, 0], Pp[1, 1]
        # [position, velocity] blocks, each the per-axis value on its diagonal (the axes
        # are independent filters); ``cov`` comes zeroed; width n: the position block only
        for i in range(n):
            cov[m, i, i] = p00
        if cov.shape[1] > n:
            for i in range(n):
                cov[m, i, n + i] = p01
                cov[m, n + i, i] = p10
                cov[m, n + i, n + i] = p11


def _update_rows(x, P, t_last, rejections, rows, z, t, q, r, gate, max_speed2, max_rejections,
                 P0, ok, restart, too_fast):  # fmt: skip
    """:meth:`BatchedPointTracks.update`'s numpy expressions, one row at a time: the
    prior, the gate, the Joseph-form update, the speed gate, and the refusal count and
    restart, written into ``x``, ``P``, ``t_last``, ``rejections`` in place and the
    masks into ``ok``, ``restart``, ``too_fast``.

    The numpy path builds a dozen (M, k, k) stacks a scan (~200 us for 390 points, most
    of it the calls and the temporaries); here each row's k x k products stay in a few
    scratch arrays. The products are numpy's, in its order ((F P) Fᵀ + Q, (A P⁻) Aᵀ +
    σ² K Kᵀ), so the numbers agree to rounding (BLAS may fuse its multiply-adds); the
    numpy path stays the reference (tests/test_estimation_filters.py).
    """
    m_rows = rows.shape[0]
    n = x.shape[1]
    k = x.shape[2]
    F = np.empty((k, k))
    Q = np.empty((k, k))
    FP = np.empty((k, k))
    Pp = np.empty((k, k))
    AP = np.empty((k, k))
    Kg = np.empty(k)
    xp = np.empty((n, k))
    y = np.empty(n)
    dt_FQ = np.nan  # the dt of F and Q: a scan's rows mostly share one
    for j in range(m_rows):
        m = rows[j]
        dt = t - t_last[m]
        if dt != dt_FQ:
            _transition_noise(dt, q, F, Q)
            dt_FQ = dt
        for i in range(n):
            for a in range(k):
                s = 0.0
                for b in range(k):
                    s += x[m, i, b] * F[a, b]
                xp[i, a] = s
        _prior_cov(F, P, m, Q, FP, Pp)
        S = Pp[0, 0] + r
        yy = 0.0
        for i in range(n):
            y[i] = z[j, i] - xp[i, 0]
            yy += y[i] * y[i]
        accept = yy / S <= gate
        for a in range(k):
            Kg[a] = Pp[a, 0] / S
        # posterior velocity: the speed gate reads it whether or not the gate passed
        v2 = 0.0
        for i in range(n):
            vi = xp[i, 1] + y[i] * Kg[1]
            v2 += vi * vi
        fast = accept and not v2 <= max_speed2
        accept = accept and not fast
        ok[j] = accept
        too_fast[j] = fast
        restart[j] = False
        if accept:
            # A = I − K e₀ᵀ: A P⁻ row a is P⁻[a] − K[a] P⁻[0]
            for a in range(k):
                for c in range(k):
                    s = 0.0
                    for b in range(k):
                        A_ab = (1.0 if a == b else 0.0) - (Kg[a] if b == 0 else 0.0)
                        s += A_ab * Pp[b, c]
                    AP[a, c] = s
            for a in range(k):
                for c in range(k):
                    s = 0.0
                    for b in range(k):
                        A_cb = (1.0 if c == b else 0.0) - (Kg[c] if b == 0 else 0.0)
                        s += AP[a, b] * A_cb
                    P[m, a, c] = s + (r * Kg[a]) * Kg[c]
            for i in range(n):
                for a in range(k):
                    x[m, i, a] = xp[i, a] + y[i] * Kg[a]
            t_last[m] = t
            rejections[m] = 0
            continue
        rejections[m] += 1
        if rejections[m] >= max_rejections:
            restart[j] = True
            for i in range(n):
                x[m, i, 0] = z[j, i]
                for a in range(1, k):
                    x[m, i, a] = 0.0
            for a in range(k):
                for c in range(k):
                    P[m, a, c] = P0[a, c]
            t_last[m] = t
            rejections[m] = 0


if numba is not None:
    from numba import types as _t

    _R1 = _t.Array(_t.float64, 1, "C", readonly=True)
    _R3 = _t.Array(_t.float64, 3, "C", readonly=True)
    # Eager (at import, cached on disk): never a compilation inside a control loop.
    _transition_noise = numba.njit(
        _t.void(_t.float64, _t.float64, _t.float64[:, ::1], _t.float64[:, ::1]),
        cache=True, nogil=True, error_model="numpy",
    )(_transition_noise)  # fmt: skip
    _M2 = _t.float64[:, ::1]
    _prior_cov = numba.njit(
        [_t.void(_M2, P3, _t.intp, _M2, _M2, _M2) for P3 in (_t.float64[:, :, ::1], _R3)],
        cache=True, nogil=True, error_model="numpy",
    )(_prior_cov)  # fmt: skip
    _update_rows = numba.njit(
        _t.void(_t.float64[:, :, ::1], _t.float64[:, :, ::1], _t.float64[::1], _t.int64[::1],
                _t.Array(_t.intp, 1, "C", readonly=True), _R1.copy(ndim=2), _t.float64,
                _t.float64, _t.float64, _t.float64, _t.float64, _t.int64,
                _R1.copy(ndim=2), _t.boolean[::1], _t.boolean[::1], _t.boolean[::1]),
        cache=True, nogil=True, error_model="numpy",
    )(_update_rows)  # fmt: skip
    _estimate_rows = numba.njit(
        _t.void(_R1.copy(ndim=3), _R3, _R1, _t.float64, _t.float64, _t.float64[:, ::1],
                _t.float64[:, ::1], _t.float64[:, :, ::1], _t.float64[::1]),
        cache=True, nogil=True, error_model="numpy",
    )(_estimate_rows)  # fmt: skip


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
        max_speed: float = float("inf"),
    ) -> None:
        self.n = n
        self.model = model
        self.r = float(sigma) ** 2
        self.P0 = model.initial_P1(sigma, sigma_v, sigma_a)
        self.gate = float(gate)
        self.max_rejections = int(max_rejections)
        self.max_speed = float(max_speed)
        k = model.order
        self.ids: list[Hashable] = []
        self._row: dict[Hashable, int] = {}
        self.x = np.zeros((0, n, k))
        self.P = np.zeros((0, k, k))
        self.t = np.zeros(0)
        # min(t), kept when t changes (once per measurement frame), so that the silence
        # test on every estimate reads a float: that reduction, on the commander's tick
        # after a frame with the caches cold, cost ~60 µs (measured)
        self._oldest = math.inf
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

    def oldest(self) -> float:
        """The earliest of :meth:`times` (inf without tracks)."""
        return self._oldest

    def _times_changed(self) -> None:
        self._oldest = float(self.t.min()) if len(self.t) else math.inf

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
        self._times_changed()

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
        self, t: float, ids: Sequence[Hashable], z: np.ndarray, *, compiled: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One measurement per id at time ``t`` (later than each track's state).

        Returns (accepted, reinitialised, too_fast) boolean masks over ``ids``; a
        gated measurement, or one whose update would make the track faster than
        ``max_speed`` (``too_fast``), leaves its track untouched unless it is the
        ``max_rejections``-th refusal in a row, which restarts the track there.

        ``compiled``: one compiled pass over the rows (``_update_rows``); False runs the
        numpy expressions below, the reference it is tested against.
        """
        rows = self.rows(ids)
        if compiled and COMPILED and len(rows):
            return self._update_compiled(float(t), rows, z)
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
        # Tested on the posterior (what the field would fly on), not on the innovation:
        # a young track's gate is wide, and one outlier there becomes its velocity.
        too_fast = ok & ~(
            np.einsum("ma,ma->m", x_new[:, :, 1], x_new[:, :, 1]) <= self.max_speed**2
        )
        ok &= ~too_fast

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
        self._times_changed()
        return ok, restart, too_fast

    def _update_compiled(
        self, t: float, rows: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = len(rows)
        ok, restart, too_fast = np.empty(m, bool), np.empty(m, bool), np.empty(m, bool)
        # The kernel writes the state in place, in its layout (kept so: concatenate and
        # boolean indexing give C-contiguous arrays); a view that is not is made one.
        for name in ("x", "P", "t", "rejections"):
            a = getattr(self, name)
            if not a.flags.c_contiguous or not a.flags.writeable:
                setattr(self, name, np.array(a, order="C"))
        if self.rejections.dtype != np.int64:
            self.rejections = self.rejections.astype(np.int64)
        _update_rows(
            self.x, self.P, self.t, self.rejections, rows, np.ascontiguousarray(z, dtype=float),
            t, self.model.q, self.r, self.gate, self.max_speed**2, self.max_rejections,
            np.ascontiguousarray(self.P0, dtype=float), ok, restart, too_fast,
        )  # fmt: skip
        self._times_changed()
        return ok, restart, too_fast

    def estimate(
        self, t: float, with_cov: bool | str = True, *, compiled: bool = True
    ) -> tuple[list, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """All tracks extrapolated to ``t`` (state unchanged).

        Returns (ids, positions (M, n), velocities (M, n), cov (M, 2n, 2n) of
        [position, velocity] (``with_cov="position"``: its position block (M, n, n);
        False: None), time of last accepted measurement (M,)).

        ``compiled``: one compiled pass (``_estimate_rows``, C-contiguous outputs);
        False runs the numpy expressions, the reference it is tested against.
        """
        n = self.n
        w = n if with_cov == "position" else 2 * n
        if not self.ids:
            return [], np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, w, w)), self.t
        if compiled and COMPILED:
            ids, pos, vel, cov, _ = self.estimate_ages(t, with_cov)
            return ids, pos, vel, cov, self.t.copy()
        dt = t - self.t
        xp, Pp = self._predict(slice(None), dt)
        cov = _joint_cov(Pp, self.n) if with_cov else None
        if with_cov == "position":
            cov = np.ascontiguousarray(cov[:, :n, :n])
        return list(self.ids), xp[:, :, 0], xp[:, :, 1], cov, self.t.copy()

    def estimate_ages(
        self, t: float, with_cov: bool | str = True
    ) -> tuple[list, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """:meth:`estimate` (compiled) with t − (time of each track's last accepted
        measurement) in place of those times: the tracker's ages, from the same pass."""
        n = self.n
        w = n if with_cov == "position" else 2 * n
        M = len(self.ids)
        if not M or not COMPILED:
            ids, pos, vel, cov, t_last = self.estimate(t, with_cov, compiled=False)
            return ids, pos, vel, cov, t - t_last
        pos, vel, ages = np.empty((M, n)), np.empty((M, n)), np.empty(M)
        # np.zeros, not zeros written by the kernel: measured, 1.5 us against 6 us more
        cov = np.zeros((M, w, w) if with_cov else (0, 0, 0))
        t = float(t)
        try:
            _estimate_rows(self.x, self.P, self.t, t, self.model.q, pos, vel, cov, ages)
        except TypeError:  # a state not C-contiguous (it is kept so): the kernel's layout
            x, P = np.ascontiguousarray(self.x), np.ascontiguousarray(self.P)
            _estimate_rows(x, P, np.ascontiguousarray(self.t), t, self.model.q, pos, vel, cov,
                           ages)  # fmt: skip
        return list(self.ids), pos, vel, cov if with_cov else None, ages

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
        self._times_changed()
