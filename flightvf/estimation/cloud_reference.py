"""The previous anonymous-cloud tracker, kept as the reference of :mod:`.cloud`.

This is the implementation that :class:`flightvf.estimation.cloud.CloudTracker`
replaced (numpy/scipy per track: ``cKDTree`` queries, ``np.unique`` on flat keys,
filterpy's ``predict``/``update`` per call), unchanged except for its names. It is
not for flights: ``tests/test_cloud_fast.py`` runs both on the same scan sequences
and checks that clusters, track ids, velocities and reported points agree, and
``bench/bench_cloud.py`` prints the fast tracker's cost as a ratio against this one
measured in the same run. The algorithm (validation, voxels, connected cells,
gated assignment, trimmed ICP with the alias re-start, CV filters, kept points) is
described in :mod:`.cloud`.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.stats import chi2

from .cloud import CLOUD_REASONS, CloudTrackerConfig, CloudUpdateReport, estimate_tracks
from .tracker import ObstacleEstimate

__all__ = ["ReferenceCloudTracker", "ReferenceCloudTrack", "voxel_downsample", "cluster_cells"]


def _flat_keys(cells: np.ndarray) -> np.ndarray:
    """Integer grid cells (K, n) -> one int64 per row, equal iff the cells are equal
    (np.unique on rows is several times slower than on a flat key)."""
    c = cells - cells.min(axis=0)
    span = c.max(axis=0) + 1
    mult = np.cumprod(np.concatenate([[1], span[:-1]]))
    return c @ mult


def voxel_downsample(P: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """The mean point of each occupied voxel (V, n) and the voxel of each input row (K,)."""
    if len(P) == 0:
        return np.zeros((0, P.shape[1])), np.zeros(0, dtype=int)
    keys = _flat_keys(np.floor(P / voxel).astype(np.int64))
    _, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    V = np.zeros((len(counts), P.shape[1]))
    for j in range(P.shape[1]):
        V[:, j] = np.bincount(inv, weights=P[:, j], minlength=len(counts))
    return V / counts[:, None], inv


def _offsets(n: int) -> np.ndarray:
    """Half of the 3ⁿ − 1 neighbour offsets (the other half is their negatives)."""
    g = np.array(np.meshgrid(*([(-1, 0, 1)] * n), indexing="ij")).reshape(n, -1).T
    keep = [tuple(o) > (0,) * n for o in g]
    return g[np.array(keep)]


def cluster_cells(P: np.ndarray, size: float) -> tuple[np.ndarray, int]:
    """Connected components of the grid cells of edge ``size`` occupied by P (K, n):
    cells touching by a face, edge or corner are connected. Returns a label per row
    and the number of clusters."""
    K, n = P.shape
    if K == 0:
        return np.zeros(0, dtype=int), 0
    c = np.floor(P / size).astype(np.int64)
    c -= c.min(axis=0)
    span = c.max(axis=0) + 3
    mult = np.cumprod(np.concatenate([[1], span[:-1]]))
    key = (c + 1) @ mult  # +1: neighbours of the border stay non-negative
    ukey, inv = np.unique(key, return_inverse=True)
    inv = inv.reshape(-1)
    C = len(ukey)
    rows, cols = [], []
    for off in _offsets(n):
        nk = ukey + off @ mult
        j = np.searchsorted(ukey, nk)
        j[j >= C] = C - 1
        hit = ukey[j] == nk
        rows.append(np.flatnonzero(hit))
        cols.append(j[hit])
    r = np.concatenate(rows)
    g = coo_matrix((np.ones(len(r)), (r, np.concatenate(cols))), shape=(C, C))
    m, lab = connected_components(g, directed=False)
    return lab[inv], m


def _rot(psi: float, n: int) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    if n == 2:
        return np.array([[c, -s], [s, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _cv_filter(n: int, x0: np.ndarray, P0: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=2 * n, dim_z=n)
    kf.x = x0.reshape(-1, 1).astype(float)
    kf.P = P0.astype(float)
    kf.H = np.hstack([np.eye(n), np.zeros((n, n))])
    return kf


def _cv_FQ(n: int, dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of the continuous white-noise-acceleration model:
    F = [[I, dt I], [0, I]], Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]."""
    I = np.eye(n)
    F = np.eye(2 * n)
    F[:n, n:] = dt * I
    Q = np.empty((2 * n, 2 * n))
    Q[:n, :n] = (q * dt**3 / 3.0) * I
    Q[:n, n:] = Q[n:, :n] = (q * dt**2 / 2.0) * I
    Q[n:, n:] = (q * dt) * I
    return F, Q


def _is_round(P2: np.ndarray, tol: float) -> bool:
    """Is the horizontal outline a circle (Kasa fit: x² + y² = 2ax + 2by + c)?"""
    if len(P2) < 5:
        return True  # too few points to see a shape
    A = np.column_stack([2 * P2[:, 0], 2 * P2[:, 1], np.ones(len(P2))])
    b = np.sum(P2 * P2, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if not r2 > 0:
        return False
    r = math.sqrt(r2)
    res = np.sqrt(np.sum((P2 - sol[:2]) ** 2, axis=1)) - r
    return float(np.sqrt(np.mean(res**2))) < tol * r


class ReferenceCloudTrack:
    """One cluster track: a filterpy CV filter on its reference point p, a scalar
    filterpy CV filter on its yaw ψ, and its model points in its own frame
    (rel = R(ψ)ᵀ (o − p)) with the time each was last seen."""

    def __init__(self, tid: int, t: float, pts: np.ndarray, cfg: CloudTrackerConfig) -> None:
        n = cfg.dimension
        self.id = tid
        self.n = n
        c = pts.mean(axis=0)
        P0 = np.diag([cfg.sigma**2] * n + [cfg.sigma_v0**2] * n)
        self.kf = _cv_filter(n, np.concatenate([c, np.zeros(n)]), P0)
        self.yaw = KalmanFilter(dim_x=2, dim_z=1)
        self.yaw.x = np.zeros((2, 1))
        self.yaw.P = np.diag([1e-12, cfg.sigma_w0**2])
        self.yaw.H = np.array([[1.0, 0.0]])
        self.yaw_observable = False
        self.t = t  # time of the filters' state
        self.last_seen = t
        self.created = t
        self.hits = 1
        self.centroid_offset = np.zeros(n)  # last measured centroid - p, in the track frame
        self.rel = pts - c
        self.rel_t = np.full(len(pts), t)
        self.extent = float(np.max(np.linalg.norm(pts - c, axis=1))) if len(pts) else 0.0
        self.out_of_view = False

    # -- state
    @property
    def p(self) -> np.ndarray:
        return self.kf.x[: self.n, 0]

    @property
    def v(self) -> np.ndarray:
        return self.kf.x[self.n :, 0]

    @property
    def psi(self) -> float:
        return float(self.yaw.x[0, 0])

    @property
    def omega(self) -> float:
        return float(self.yaw.x[1, 0])

    def predict(self, t: float, cfg: CloudTrackerConfig) -> None:
        dt = t - self.t
        if dt <= 0.0:
            return
        F, Q = _cv_FQ(self.n, dt, cfg.q)
        self.kf.predict(F=F, Q=Q)
        Fy, Qy = _cv_FQ(1, dt, cfg.q_yaw if self.yaw_observable else 1e-12)
        self.yaw.predict(F=Fy, Q=Qy)
        self.t = t

    def state_at(self, t: float, cfg: CloudTrackerConfig):
        """(p, v, ψ, ω, P) extrapolated to t without changing the track."""
        dt = max(t - self.t, 0.0)
        F, Q = _cv_FQ(self.n, dt, cfg.q)
        x = F @ self.kf.x[:, 0]
        P = F @ self.kf.P @ F.T + Q
        n = self.n
        return x[:n], x[n:], self.psi + dt * self.omega, self.omega, P

    def is_static(self, cfg: CloudTrackerConfig) -> bool:
        """Speed below ``static_speed`` and yaw rate below ``static_yaw_rate`` (after 3
        scans). Not "within noise of zero": a noisy track of a moving object must keep
        its velocity (calling it static drops the feed-forward, the unsafe side)."""
        slow = float(np.linalg.norm(self.v)) < cfg.static_speed
        still = abs(self.omega) < cfg.static_yaw_rate
        return slow and still and self.hits >= 3

    def world_points(self, p: np.ndarray, psi: float) -> np.ndarray:
        return p + self.rel @ _rot(psi, self.n).T


class ReferenceCloudTracker:
    """Tracks of anonymous clusters; ``update(t, points)`` per scan, ``estimate(t)``."""

    def __init__(self, config: CloudTrackerConfig | None = None, **overrides) -> None:
        if config is None:
            config = CloudTrackerConfig(**overrides)
        elif overrides:
            from dataclasses import replace  # noqa: PLC0415

            config = replace(config, **overrides)
        self.cfg = config
        self.tracks: list[ReferenceCloudTrack] = []
        self.t_last: float | None = None
        self._next_id = 0
        self.stats: dict[str, int] = {r: 0 for r in CLOUD_REASONS}
        self.stats.update(
            scans=0,
            accepted=0,
            created=0,
            dropped=0,
            matched=0,
            icp_fallback=0,
            icp_realigned=0,
            yaw_gated=0,
            fragments=0,
            peak_tracks=0,  # most tracks alive after a scan: ghosts, not re-acquisitions
        )
        self._gate = float(chi2.ppf(config.gate_probability, config.dimension))
        self._gate1 = float(chi2.ppf(config.gate_probability, 1))
        self.rng = np.random.default_rng(config.seed)

    # ------------------------------------------------------------------ update
    def update(self, t: float, points: np.ndarray, sees=None) -> CloudUpdateReport:
        """One scan at time t: world-frame returns (K, n).

        ``sees(points (K, n)) -> bool (K,)``, if given, says which world points the
        sensor looked at this scan (field of view and range). A track the sensor did
        not look at is *out of view*, not missing: it is kept for ``max_unseen`` s
        instead of ``max_silence`` (its points extrapolated for at most
        ``max_silence``, then held), so turning the sensor away does not delete an
        obstacle from the field."""
        cfg = self.cfg
        n = cfg.dimension
        rep = CloudUpdateReport()
        P = np.asarray(points, dtype=float).reshape(-1, n)
        if not math.isfinite(t):
            self._refuse(rep, "non_finite_time", len(P))
            return rep
        if self.t_last is not None and t <= self.t_last:
            self._refuse(rep, "duplicate_timestamp" if t == self.t_last else "out_of_order", len(P))
            return rep
        finite = np.all(np.isfinite(P), axis=1)
        if not finite.all():
            self._refuse(rep, "non_finite", int((~finite).sum()))
            P = P[finite]
        inside = np.all(np.abs(P) <= cfg.max_abs_position, axis=1)
        if not inside.all():
            self._refuse(rep, "out_of_range", int((~inside).sum()))
            P = P[inside]
        self.t_last = t
        self.stats["scans"] += 1
        for tr in self.tracks:
            # extrapolated at most max_silence past its last measurement, then held
            tr.predict(min(t, tr.last_seen + cfg.max_silence), cfg)
        clusters = self._segment(P, rep)
        rep.clusters = len(clusters)
        matched = self._associate(t, clusters, rep)
        for j, (V, _raw) in enumerate(clusters):
            if j not in matched:
                tr = ReferenceCloudTrack(self._next_id, t, V, cfg)
                self._next_id += 1
                self.tracks.append(tr)
                rep.created.append(tr.id)
                self.stats["created"] += 1
        # drop silent tracks and old model points
        keep = []
        for tr in self.tracks:
            if tr.last_seen != t and sees is not None:
                p, _, psi, _, _ = tr.state_at(min(t, tr.last_seen + cfg.max_silence), cfg)
                tr.out_of_view = not bool(np.any(sees(tr.world_points(p, psi))))
            elif tr.last_seen == t:
                tr.out_of_view = False
            limit = cfg.max_unseen if tr.out_of_view else cfg.max_silence
            if t - tr.last_seen > limit:
                self.stats["dropped"] += 1
                continue
            old = tr.rel_t < t - max(cfg.keep_points, 0.0) - 1e-9
            if old.any() and tr.last_seen == t:  # unseen tracks keep their last points
                tr.rel, tr.rel_t = tr.rel[~old], tr.rel_t[~old]
            keep.append(tr)
        self.tracks = keep
        self.stats["peak_tracks"] = max(self.stats["peak_tracks"], len(keep))
        rep.accepted = len(P)
        self.stats["accepted"] += len(P)
        return rep

    def _refuse(self, rep: CloudUpdateReport, reason: str, k: int) -> None:
        if k:
            self.stats[reason] += k
            rep.rejected[reason] = rep.rejected.get(reason, 0) + k

    def _segment(self, P: np.ndarray, rep: CloudUpdateReport) -> list[tuple[np.ndarray, int]]:
        cfg = self.cfg
        if len(P) == 0:
            return []
        V, vox = voxel_downsample(P, cfg.voxel)
        raw_per_voxel = np.bincount(vox, minlength=len(V))
        lab, m = cluster_cells(V, cfg.cluster_distance)
        out = []
        raw = np.bincount(lab, weights=raw_per_voxel, minlength=m).astype(int)
        order = np.argsort(lab, kind="stable")
        bounds = np.searchsorted(lab[order], np.arange(m + 1))
        for k in range(m):
            if raw[k] < cfg.min_points:
                self._refuse(rep, "clutter", int(raw[k]))
                continue
            out.append((V[order[bounds[k] : bounds[k + 1]]], int(raw[k])))
        return out

    def _associate(self, t: float, clusters, rep: CloudUpdateReport) -> set[int]:
        cfg = self.cfg
        n = cfg.dimension
        T, C = len(self.tracks), len(clusters)
        if T == 0 or C == 0:
            return set()
        cent = np.array([V.mean(axis=0) for V, _ in clusters])
        ext = np.array([float(np.max(np.linalg.norm(V - c, axis=1))) for (V, _), c in
                        zip(clusters, cent)])  # fmt: skip
        cost = np.full((T, C), np.inf)
        near = np.zeros((T, C), dtype=bool)
        for i, tr in enumerate(self.tracks):
            pc = tr.p + _rot(tr.psi, n) @ tr.centroid_offset
            e = cent - pc
            Ppp = tr.kf.P[:n, :n]
            for j in range(C):
                s = cfg.gate_floor + (max(ext[j], tr.extent)) / 3.0
                S = Ppp + (s * s + cfg.sigma**2) * np.eye(n)
                d2 = float(e[j] @ np.linalg.solve(S, e[j]))
                if d2 <= self._gate:
                    cost[i, j] = d2
                elif np.linalg.norm(e[j]) < 2.0 * (ext[j] + tr.extent + cfg.cluster_distance):
                    near[i, j] = True
        big = 1e12
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
        matched = set()
        pairs = {int(i): [int(j)] for i, j in zip(rows, cols) if np.isfinite(cost[i, j])}
        matched.update(j for js in pairs.values() for j in js)
        # A fragment of a matched track's object (the cluster split by dropouts or an
        # occlusion) is measured with it rather than starting a ghost track.
        if pairs and len(matched) < C:
            trees = {
                i: cKDTree(self.tracks[i].world_points(self.tracks[i].p, self.tracks[i].psi))
                for i in pairs
            }
            for j in range(C):
                if j in matched:
                    continue
                best, gap = None, 1.5 * cfg.cluster_distance
                for i, tree in trees.items():
                    d = float(np.min(tree.query(clusters[j][0])[0]))
                    if d < gap:
                        best, gap = i, d
                if best is not None:
                    pairs[best].append(j)
                    matched.add(j)
                    self.stats["fragments"] += 1
        for i, js in pairs.items():
            V = np.concatenate([clusters[j][0] for j in js])
            self._measure(self.tracks[i], t, V)
            rep.matched += 1
            self.stats["matched"] += 1
        for j in range(C):
            if j not in matched and near[:, j].any():
                self._refuse(rep, "gated", 1)
        return matched

    def _icp(
        self,
        src: np.ndarray,
        dst: np.ndarray,
        c: np.ndarray,
        with_yaw: bool,
        init: np.ndarray | None = None,
    ):
        """Align src (the track's points at the predicted pose) to dst (the new cluster)
        about the reference c: dst ≈ R(δψ)(src − c) + c + δt, starting from δt = ``init``
        (0). Returns (δt, δψ, ok)."""
        cfg = self.cfg
        n = src.shape[1]
        if len(dst) > cfg.icp_max_points:
            dst = dst[self.rng.integers(0, len(dst), cfg.icp_max_points)]
        if len(src) > 2 * cfg.icp_max_points:
            src = src[self.rng.integers(0, len(src), 2 * cfg.icp_max_points)]
        if len(src) < 3 or len(dst) < 3 or cfg.icp_iterations == 0:
            return np.zeros(n), 0.0, False
        tree = cKDTree(src)
        dt_ = np.zeros(n) if init is None else np.asarray(init, dtype=float).copy()
        dpsi = 0.0
        ok = False
        for _ in range(cfg.icp_iterations):
            # move dst back by the current estimate, match to src; keep mutual nearest
            # neighbours only (a face seen for the first time has no partner in the
            # model and must not drag the fit), trimmed at 3 × the median distance
            Rm = _rot(-dpsi, n)
            back = (dst - c - dt_) @ Rm.T + c
            dist, idx = tree.query(back)
            # one partner per model point (its nearest measurement): a cheap stand-in
            # for mutual nearest neighbours without a second tree
            order = np.lexsort((dist, idx))
            first = np.ones(len(order), dtype=bool)
            first[1:] = idx[order[1:]] != idx[order[:-1]]
            mutual = np.zeros(len(idx), dtype=bool)
            mutual[order[first]] = True
            lim = max(3.0 * float(np.median(dist[mutual])), 1.5 * cfg.voxel)
            use = mutual & (dist <= lim)
            if use.sum() < 3:
                break
            a = src[idx[use]] - c  # model, about c
            b = dst[use] - c  # measurement, about c
            am, bm = a.mean(axis=0), b.mean(axis=0)
            if with_yaw:
                A, B = a[:, :2] - am[:2], b[:, :2] - bm[:2]
                num = float(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]))
                den = float(np.sum(A[:, 0] * B[:, 0] + A[:, 1] * B[:, 1]))
                new_psi = math.atan2(num, den)
            else:
                new_psi = 0.0
            new_t = bm - _rot(new_psi, n) @ am
            step = abs(new_psi - dpsi) + float(np.linalg.norm(new_t - dt_))
            dpsi, dt_ = new_psi, new_t
            ok = True
            if step < 1e-5:
                break
        return dt_, dpsi, ok

    def _fit_cost(
        self, src: np.ndarray, dst: np.ndarray, c: np.ndarray, dt_: np.ndarray, dpsi: float
    ) -> float:
        """Two-sided truncated chamfer cost of src moved by (δt, δψ) about c against dst:
        the mean of min(d, τ)² from each set to the other, τ = 2 voxels. Unlike ICP's
        one-sided, trimmed pairing, points left without a partner on either side count."""
        if len(src) == 0 or len(dst) == 0:
            return math.inf
        tau = 2.0 * self.cfg.voxel
        moved = (src - c) @ _rot(dpsi, src.shape[1]).T + c + dt_
        d1 = cKDTree(dst).query(moved)[0]
        d2 = cKDTree(moved).query(dst)[0]
        return float(np.mean(np.minimum(d1, tau) ** 2) + np.mean(np.minimum(d2, tau) ** 2))

    def _measure(self, tr: ReferenceCloudTrack, t: float, V: np.ndarray) -> None:
        cfg = self.cfg
        n = cfg.dimension
        tr.predict(t, cfg)  # a held (long unseen) track resumes from its hold
        p_pred, psi_pred = tr.p.copy(), tr.psi
        src = tr.world_points(p_pred, psi_pred)
        tr.yaw_observable = cfg.yaw_rate and not _is_round(
            np.concatenate([tr.rel, (V - p_pred) @ _rot(psi_pred, n)])[:, :2], cfg.round_tolerance
        )
        dt_, dpsi, ok = self._icp(src, V, p_pred, tr.yaw_observable)
        # A face re-sampled by fixed beams fits itself shifted by one beam spacing as
        # well as unshifted: ICP started at the prediction stays on such an alias and
        # the velocity locks onto spacing / scan period (tests: the beam lattice). A
        # second start at the centroid shift, kept if the two-sided fit of the last
        # scan's points is clearly better (an alias leaves a column unmatched at each end).
        pc = p_pred + _rot(psi_pred, n) @ tr.centroid_offset
        shift = V.mean(axis=0) - pc
        if ok and float(np.linalg.norm(shift - dt_)) > cfg.realign_threshold * cfg.voxel:
            dt2, dpsi2, ok2 = self._icp(src, V, p_pred, tr.yaw_observable, init=shift)
            if ok2:
                last = src[tr.rel_t == tr.last_seen]
                # clearly better only: dropouts move the centroid of a static wall
                if self._fit_cost(last, V, p_pred, dt2, dpsi2) < 0.5 * self._fit_cost(
                    last, V, p_pred, dt_, dpsi
                ):
                    dt_, dpsi = dt2, dpsi2
                    self.stats["icp_realigned"] += 1
        R = cfg.sigma**2 * np.eye(n)
        if ok:
            z = p_pred + dt_
        else:
            self.stats["icp_fallback"] += 1
            pc = p_pred + _rot(psi_pred, n) @ tr.centroid_offset
            z = p_pred + (V.mean(axis=0) - pc)
            s = cfg.gate_floor + tr.extent / 3.0
            R = (cfg.sigma**2 + s * s) * np.eye(n)
        tr.kf.update(z.reshape(-1, 1), R=R)
        if tr.yaw_observable and ok:
            # A yaw from points spread over a horizontal radius ρ is known to about σ/ρ;
            # an innovation beyond the gate is an ICP failure (a face seen for the first
            # time, a sliding fit), not a turn: refused and counted.
            rho = float(np.sqrt(np.mean(np.sum((V[:, :2] - V[:, :2].mean(axis=0)) ** 2, axis=1))))
            s_psi = max(cfg.sigma_yaw, cfg.sigma / max(rho, cfg.voxel))
            S = float(tr.yaw.P[0, 0]) + s_psi**2
            if dpsi * dpsi / S <= self._gate1:
                tr.yaw.update(np.array([[psi_pred + dpsi]]), R=np.array([[s_psi**2]]))
            else:
                self.stats["yaw_gated"] += 1
        p, psi = tr.p, tr.psi
        Rt = _rot(psi, n)
        rel_new = (V - p) @ Rt  # R(ψ)ᵀ (o − p) for each row
        tr.centroid_offset = rel_new.mean(axis=0)
        # model: every new point (so the scan's points are reported exactly as seen),
        # plus the old points in voxels the new ones do not occupy
        if len(tr.rel):
            cells = np.floor(np.concatenate([rel_new, tr.rel]) / cfg.voxel).astype(np.int64)
            keys = _flat_keys(cells)
            old = ~np.isin(keys[len(rel_new) :], keys[: len(rel_new)])
            tr.rel = np.concatenate([rel_new, tr.rel[old]])
            tr.rel_t = np.concatenate([np.full(len(rel_new), t), tr.rel_t[old]])
        else:
            tr.rel, tr.rel_t = rel_new, np.full(len(rel_new), t)
        # Re-anchor the reference point at the model's centroid: p' = p + R m,
        # v' = v + ω e_z × R m, rel' = rel − m (the same rigid motion, re-parametrised).
        # A reference far from the points would couple yaw errors into translation.
        m = tr.rel.mean(axis=0)
        d = Rt @ m
        tr.kf.x[:n, 0] += d
        if tr.yaw_observable:
            tr.kf.x[n, 0] -= tr.omega * d[1]
            tr.kf.x[n + 1, 0] += tr.omega * d[0]
        tr.rel = tr.rel - m
        tr.centroid_offset = tr.centroid_offset - m
        tr.extent = float(np.max(np.linalg.norm(rel_new - m - tr.centroid_offset, axis=1)))
        tr.last_seen = t
        tr.hits += 1

    # ---------------------------------------------------------------- estimate
    def estimate(self, t: float, with_cov: bool = False) -> ObstacleEstimate:
        """As :meth:`flightvf.estimation.cloud.CloudTracker.estimate` (the same code)."""
        return estimate_tracks(self.tracks, self.cfg, t, with_cov)

    def track_ages(self, t: float) -> dict[int, float]:
        return {tr.id: max(t - tr.last_seen, 0.0) for tr in self.tracks}
