"""The compiled cloud tracker against its reference (the previous numpy implementation).

``CloudTracker`` computes with numba kernels what ``ReferenceCloudTracker`` computes
with numpy/scipy/filterpy, and draws ICP's random subsets from numpy's own stream:
on the same scans the two must agree on every cluster, track, id, refusal and
count, and on the reported points and velocities to rounding. Then the kernels one
by one against what they replace (cKDTree, np.unique + connected_components,
filterpy's predict/update, Generator.integers, lstsq), and no compilation inside
``update``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.spatial import cKDTree

from flightvf.estimation import (
    cloud,
    cloud_align,
    cloud_assign,
    cloud_grid,
    cloud_kalman,
    cloud_measure,
    cloud_nn,
    cloud_random,
)
from flightvf.estimation import cloud_reference as ref
from flightvf.estimation.cloud import CloudTracker, CloudTrackerConfig

TOL = 1e-9  # m, m/s: rounding, not behaviour


def _boxes(rng, t, n_returns=2000, k=4):
    """Near faces of k moving, turning 0.5 m boxes and a static wall (3-D), 1 cm noise,
    20 % dropouts, re-sampled every scan (as bench/bench_cloud.py)."""
    per = n_returns // (k + 1)
    out = []
    for j in range(k):
        ang = 2 * np.pi * j / k
        c = np.array([4 * np.cos(ang), 4 * np.sin(ang), 1.0]) + t * np.array(
            [np.cos(ang + 1), np.sin(ang + 1), 0.0]
        )
        u = rng.uniform(-0.25, 0.25, (per, 3))
        face = rng.integers(0, 2, per)
        u[face == 0, 0] = -0.25 * np.sign(c[0])
        u[face == 1, 1] = -0.25 * np.sign(c[1])
        psi = 0.3 * t * (1 if j % 2 else -1)
        R = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        out.append(c + u @ R.T)
    wall = np.column_stack([np.full(per, 7.0), rng.uniform(-5, 5, per), rng.uniform(0.2, 2.5, per)])
    P = np.concatenate(out + [wall])
    keep = rng.random(len(P)) >= 0.2
    return P[keep] + 0.01 * rng.standard_normal((int(keep.sum()), 3))


def _same(a, b, t):
    """Estimates of the two trackers at t agree (ids, points, velocities, ages, cov)."""
    ea, eb = a.estimate(t, with_cov=True), b.estimate(t, with_cov=True)
    assert ea.ids == eb.ids
    assert ea.points.shape == eb.points.shape
    np.testing.assert_allclose(ea.points, eb.points, rtol=0, atol=TOL)
    np.testing.assert_allclose(ea.velocities, eb.velocities, rtol=0, atol=TOL)
    np.testing.assert_allclose(ea.ages, eb.ages, rtol=0, atol=TOL)
    np.testing.assert_allclose(ea.cov, eb.cov, rtol=1e-9, atol=1e-12)
    for ta, tb in zip(a.tracks, b.tracks):
        assert (ta.id, ta.hits, ta.yaw_observable, ta.out_of_view) == (
            tb.id, tb.hits, tb.yaw_observable, tb.out_of_view,
        )  # fmt: skip
        np.testing.assert_array_equal(ta.rel_t, tb.rel_t)
        assert abs(ta.omega - tb.omega) < TOL


def _report(r):
    return (r.accepted, r.clusters, r.matched, r.created, r.rejected)


# (the alias re-start's trigger at its default of one voxel, and at the half voxel it was)
@pytest.mark.parametrize(("n_returns", "realign"), [(600, 1.0), (3000, 1.0), (600, 0.5)])
def test_same_as_reference_on_moving_boxes_3d(n_returns, realign):
    rng = np.random.default_rng(3)
    cfg = CloudTrackerConfig(dimension=3, sigma=0.01, realign_threshold=realign)
    a, b = CloudTracker(cfg), ref.ReferenceCloudTracker(cfg)
    for k in range(30):
        P = _boxes(rng, 0.1 * k, n_returns)
        assert _report(a.update(0.1 * k, P)) == _report(b.update(0.1 * k, P)), k
        _same(a, b, 0.1 * k + 0.03)
    assert a.stats == b.stats
    # the scene exercised what it should: tracks, yaw, both ICP paths
    assert len(a.tracks) >= 5 and a.stats["matched"] > 100
    assert any(tr.yaw_observable for tr in a.tracks)
    assert a.stats["icp_realigned"] > 0 and a.stats["fragments"] > 0
    assert a.rng.bit_generator.state == b.rng.bit_generator.state  # the same draws


def _square_scan(rng, t, c0, v, w, side=0.8, k=16, sensor=(0.0, 0.0), dropout=0.2):
    s = np.linspace(-side / 2, side / 2, k + 1)[:-1] + side / (2 * k)
    P, N = [], []
    for a_, nrm in (((1, 0), (0, -1)), ((0, 1), (1, 0)), ((-1, 0), (0, 1)), ((0, -1), (-1, 0))):
        a_, nrm = np.array(a_, float), np.array(nrm, float)
        P.append(nrm * side / 2 + s[:, None] * a_)
        N.append(np.tile(nrm, (k, 1)))
    P, N = np.concatenate(P), np.concatenate(N)
    psi = w * t
    R = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    Pw, Nw = np.asarray(c0) + np.asarray(v) * t + P @ R.T, N @ R.T
    vis = np.sum(Nw * (np.asarray(sensor) - Pw), axis=1) > 0
    keep = vis & (rng.random(len(Pw)) >= dropout)
    return Pw[keep] + 0.005 * rng.standard_normal((int(keep.sum()), 2))


def test_same_as_reference_in_2d_with_refusals_gaps_and_field_of_view():
    """Two squares (one turning), NaN/inf and far returns, an out-of-order and a
    duplicate scan, clutter, a scan that misses one object, and a field of view that
    turns away: every branch the tracker has, on both."""
    rng = np.random.default_rng(7)
    cfg = CloudTrackerConfig(dimension=2, sigma=0.01, max_silence=0.3, keep_points=0.3)
    a, b = CloudTracker(cfg), ref.ReferenceCloudTracker(cfg)
    t = 0.0
    for k in range(40):
        t = 0.1 * k
        P1 = _square_scan(rng, t, (2.0, 0.0), (0.5, 0.2), 1.0)
        P2 = _square_scan(rng, t, (-1.5, 2.0), (0.0, -0.3), 0.0, side=0.5)
        parts = [P1] if 15 <= k < 22 else [P1, P2]  # the second square unseen for 0.7 s
        if k % 5 == 0:
            parts.append(np.array([[np.nan, 1.0], [np.inf, 0.0], [3e6, 0.0], [6.0, 6.0]]))
        P = np.concatenate(parts)

        def sees(pts, t=t):  # a sensor that looks only at x > 0 after 2.5 s
            return pts[:, 0] > 0 if t > 2.5 else np.ones(len(pts), dtype=bool)

        assert _report(a.update(t, P, sees=sees)) == _report(b.update(t, P, sees=sees)), k
        if k == 10:  # out of order and duplicate: refused whole, counted
            assert _report(a.update(t - 0.05, P)) == _report(b.update(t - 0.05, P))
            assert _report(a.update(t, P)) == _report(b.update(t, P))
        _same(a, b, t + 0.05)
    assert a.stats == b.stats
    for key in ("non_finite", "out_of_range", "out_of_order", "duplicate_timestamp",
                "clutter", "dropped", "created"):  # fmt: skip
        assert a.stats[key] > 0, key


def test_kalman_kernels_are_filterpy():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3):
        for _ in range(20):
            kf = KalmanFilter(dim_x=2 * n, dim_z=n)
            kf.H = np.hstack([np.eye(n), np.zeros((n, n))])
            A = rng.standard_normal((2 * n, 2 * n))
            kf.P = A @ A.T + 0.1 * np.eye(2 * n)
            kf.x = rng.standard_normal((2 * n, 1))
            x, P = kf.x[:, 0].copy(), kf.P.copy()
            dt, q, r = rng.uniform(0.01, 0.5), rng.uniform(0.1, 2), rng.uniform(1e-4, 1)
            F, Q = ref._cv_FQ(n, dt, q)
            kf.predict(F=F, Q=Q)
            cloud_kalman.cv_predict(x, P, dt, q)
            np.testing.assert_allclose(x, kf.x[:, 0], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(P, kf.P, rtol=1e-11, atol=1e-12)
            z = rng.standard_normal(n)
            kf.update(z.reshape(-1, 1), R=r * np.eye(n))
            cloud_kalman.position_update(x, P, z, r)
            np.testing.assert_allclose(x, kf.x[:, 0], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(P, kf.P, rtol=1e-10, atol=1e-12)


def test_random_draws_are_numpys():
    for seed in (0, 1, 12345):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        st = cloud_random.load_state(a)
        for n, m in [(160, 150), (400, 300), (7, 5), (1, 3), (2**32, 4), (12000, 300), (2, 9)]:
            np.testing.assert_array_equal(cloud_random.integers(st, n, m), b.integers(0, n, m))
        cloud_random.store_state(a, st)
        assert a.bit_generator.state == b.bit_generator.state
        assert a.random() == b.random()  # and numpy continues the same stream


@pytest.mark.parametrize("n", [2, 3])
def test_grid_nearest_is_exact(n):
    rng = np.random.default_rng(n)
    for trial in range(20):
        X = rng.uniform(-1, 1, (int(rng.integers(1, 400)), n)) * rng.uniform(0.05, 5, n)
        if trial % 3 == 0:
            X[:, -1] = 0.3  # a flat set (a wall): one layer of cells
        Q = rng.uniform(-3, 3, (300, n)) * rng.uniform(0.05, 5)  # near and far queries
        grid = cloud_nn.build(np.ascontiguousarray(X), float(rng.uniform(0.01, 0.3)))
        d, i = cloud_nn.nearest_all(grid, Q, math.inf)
        d0, i0 = cKDTree(X).query(Q)
        np.testing.assert_allclose(d, d0, rtol=1e-12, atol=1e-12)
        assert np.mean(i == i0) > 0.99  # (ties only)
        # hinted (any hint), then moving a little call after call as in ICP (the
        # partner kept without a search while the bounds allow): still exact
        dist, idx = np.empty(len(Q)), np.empty(len(Q), dtype=np.int64)
        hints = rng.integers(-1, len(X), len(Q))
        lb, prev = np.zeros(len(Q)), Q.copy()
        Qk = Q.copy()
        for step in range(6):
            cloud_nn.nearest_all_hinted(grid, Qk, dist, idx, hints, lb, prev)
            dk, ik = cKDTree(X).query(Qk)
            np.testing.assert_allclose(dist, dk, rtol=1e-12, atol=1e-12)
            assert np.mean(idx == ik) > 0.99
            Qk = Qk + rng.normal(0, [0.05, 0.01, 0.002, 1e-4, 0.0, 0.02][step], Qk.shape)
        # truncated: inf beyond rmax, exact below
        rmax = float(np.median(d0))
        dt, _ = cloud_nn.nearest_all(grid, Q, rmax)
        assert np.array_equal(np.isinf(dt), d0 >= rmax)
        np.testing.assert_allclose(dt[d0 < rmax], d0[d0 < rmax], rtol=1e-12)
        A = Q[:20]
        md = cloud_nn.min_distance(A, np.ascontiguousarray(X), 0.5)
        m0 = float(cKDTree(X).query(A)[0].min())
        assert (md == math.inf) if m0 >= 0.5 else md == pytest.approx(m0, rel=1e-12)


@pytest.mark.parametrize("n", [2, 3])
def test_nearest_bound_is_below_every_other_point(n):
    """nearest's lower bound (what lets the next ICP iteration keep a partner without a
    search) is at most the distance to every point but the answer, whether the search
    started from the rings or from a hint (any point); queries on the set, between its
    points and beyond its box. test_grid_nearest_is_exact checks the answers the bound
    leads to; this checks the bound itself, on every query."""
    rng = np.random.default_rng(40 + n)
    for trial in range(20):
        X = rng.uniform(-1, 1, (int(rng.integers(2, 300)), n)) * rng.uniform(0.05, 2, n)
        if trial % 3 == 0:
            X[:, -1] = 0.3
        h = float(rng.uniform(0.02, 0.4))
        grid = cloud_nn.build(np.ascontiguousarray(X), h)
        h = grid[1]  # (doubled while the box has more cells than points)
        near = X[rng.integers(0, len(X), 100)] + rng.normal(0, 0.3 * h, (100, n))
        far = rng.uniform(-4, 4, (100, n))
        Q = np.column_stack([np.concatenate([near, far]), np.zeros((200, 3 - n))])
        for q in Q:
            for hint in (-1, int(rng.integers(0, len(X)))):
                d2, row, pos, low = cloud_nn.nearest(grid, *q, math.inf, hint)
                dall = np.linalg.norm(X - q[:n], axis=1)
                assert d2 == pytest.approx(dall.min() ** 2, rel=1e-12, abs=1e-300)
                assert grid[5][pos] == row
                others = np.delete(dall, row)
                if len(others):
                    assert low <= others.min() + 1e-12


@pytest.mark.parametrize("n", [2, 3])
def test_truncated_nearest_is_exact(n):
    """nearest_within (the chamfer cost's query: only the cube q ± rmax is scanned) is
    cKDTree's distance below rmax and inf at or beyond it, on any cell edge."""
    rng = np.random.default_rng(20 + n)
    for trial in range(20):
        X = rng.uniform(-1, 1, (int(rng.integers(1, 400)), n)) * rng.uniform(0.05, 5, n)
        if trial % 3 == 0:
            X[:, -1] = 0.3
        Q = rng.uniform(-3, 3, (300, n)) * rng.uniform(0.05, 5)
        rmax = float(rng.uniform(0.02, 0.5))
        grid = cloud_nn.build(np.ascontiguousarray(X), float(rng.uniform(0.5, 2.0)) * rmax)
        d0 = cKDTree(X).query(Q)[0]
        Q3 = np.column_stack([Q, np.zeros((len(Q), 3 - n))])
        d2 = np.array([cloud_nn.nearest_within(grid, *q, rmax) for q in Q3])
        assert np.array_equal(np.isinf(d2), d0 >= rmax)
        np.testing.assert_allclose(np.sqrt(d2[d0 < rmax]), d0[d0 < rmax], rtol=1e-12)


@pytest.mark.parametrize("n", [2, 3])
def test_alias_decision_is_the_references_costs(n):
    """The second ICP start wins iff its chamfer cost is under half the first's: the
    compiled decision (which stops summing once the second cost cannot get under that)
    is the reference's comparison of the two full costs, and fit_costs its values."""
    rng = np.random.default_rng(30 + n)
    tr = ref.ReferenceCloudTracker(CloudTrackerConfig(dimension=n, voxel=0.05))
    tau = 0.1
    wins = 0
    for trial in range(60):
        src = rng.uniform(-0.4, 0.4, (int(rng.integers(1, 200)), n))
        src[: len(src) // 2, 0] = 0.4  # a face and a volume: lattice-like and not
        c = rng.normal(0, 1, n)
        src = np.ascontiguousarray(src + c)
        dt1, dt2 = rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)
        p1, p2 = rng.normal(0, 0.05), rng.normal(0, 0.05)
        if trial % 4 == 0:  # dst is src moved by the second motion: it should win
            dt1 = dt2 + rng.normal(0, 0.08, n)
        dst = (src - c) @ cloud._rot(p2, n).T + c + dt2
        dst = dst[rng.random(len(dst)) < 0.8]
        dst = dst + rng.normal(0, 0.005, dst.shape)
        dst = np.ascontiguousarray(dst[: int(rng.integers(0, len(dst) + 1))])
        f1 = tr._fit_cost(src, dst, c, dt1, p1)
        f2 = tr._fit_cost(src, dst, c, dt2, p2)
        g1, g2 = cloud_align.fit_costs(src, dst, c, dt1, p1, dt2, p2, tau)
        if len(dst):
            np.testing.assert_allclose([g1, g2], [f1, f2], rtol=1e-12)
        else:
            assert g1 == g2 == math.inf
        win = cloud_align.second_start_wins(src, dst, c, dt1, p1, dt2, p2, tau)
        assert win == (f2 < 0.5 * f1), trial
        wins += win
    assert 0 < wins < 60  # both outcomes exercised


@pytest.mark.parametrize("n", [2, 3])
def test_voxels_cells_and_shape_are_the_references(n):
    rng = np.random.default_rng(10 + n)
    off = cloud_grid.neighbour_offsets(n)
    for _ in range(20):
        P = rng.uniform(-3, 3, (int(rng.integers(1, 3000)), n)) * rng.uniform(0.1, 2)
        V0, i0 = ref.voxel_downsample(P, 0.05)
        V1, i1 = cloud.voxel_downsample(P, 0.05)
        np.testing.assert_array_equal(i0, i1)
        np.testing.assert_array_equal(V0, V1)
        l0, m0 = ref.cluster_cells(V0, 0.25)
        l1, m1 = cloud_grid.cell_labels(V0, 0.25, off)
        assert m0 == m1
        np.testing.assert_array_equal(l0, l1)
    for kind in ("circle", "square", "line", "few"):
        k = 4 if kind == "few" else 60
        a = rng.uniform(0, 2 * np.pi, k)
        if kind == "circle":
            X = np.column_stack([np.cos(a), np.sin(a)]) * 0.3
        elif kind == "square":
            X = np.column_stack([np.clip(1.5 * np.cos(a), -1, 1), np.clip(1.5 * np.sin(a), -1, 1)])
        else:
            X = np.column_stack([np.linspace(-2, 2, k), np.zeros(k)])
        X = X + 0.002 * rng.standard_normal(X.shape)
        Xn = np.column_stack([X, np.zeros((k, n - 2))]) if n == 3 else X
        half = k // 2
        p, psi = np.zeros(n), 0.0
        fast = cloud_align.is_round(
            np.ascontiguousarray(Xn[:half]), np.ascontiguousarray(Xn[half:]), p, psi, 0.08
        )
        assert fast == ref._is_round(X, 0.08), kind


@pytest.mark.parametrize("n", [2, 3])
def test_icp_on_drawn_subsets_is_icp_on_the_rows(n):
    """ICP's subsets are drawn with replacement, so rows repeat. icp_drawn searches
    each distinct drawn point once (queries and grid), given which draw came first;
    the result is icp's on the repeated rows, bit for bit."""
    rng = np.random.default_rng(40 + n)
    for trial in range(30):
        model = rng.uniform(-0.3, 0.3, (int(rng.integers(3, 500)), n))
        model[: len(model) // 2, 0] = -0.3  # a face
        cloud_pts = model[rng.random(len(model)) < 0.7] + rng.normal(0, 0.01, (1, n))
        if len(cloud_pts) < 3:
            continue
        c = rng.normal(0, 1, n)
        psi = rng.normal(0, 0.05)
        cloud_pts = (cloud_pts @ cloud._rot(psi, n).T) + c + rng.normal(0, 0.005, cloud_pts.shape)
        si = rng.integers(0, len(model), int(rng.integers(3, 400)))
        di = rng.integers(0, len(cloud_pts), int(rng.integers(3, 200)))
        src = np.ascontiguousarray(model[si] + c)
        dst = np.ascontiguousarray(cloud_pts[di])
        init = rng.normal(0, 0.02, n)
        for yaw in (False, True):
            a = cloud_align.icp(src, dst, c, yaw, init, 4, 0.05)
            b = cloud_align.icp_drawn(
                src, cloud_align.first_draws(si, len(model)),
                dst, cloud_align.first_draws(di, len(cloud_pts)), c, yaw, init, 4, 0.05,
            )  # fmt: skip
            assert a[2] == b[2] and a[1] == b[1], trial
            np.testing.assert_array_equal(a[0], b[0])


def test_radix_argsort_is_numpys_stable_argsort():
    """The voxels' and cells' order (flat keys, as np.unique sorts them) comes from a
    radix sort: numpy's stable argsort on any int64 keys (ties, one key, wide ranges)."""
    rng = np.random.default_rng(5)
    cases = [np.zeros(0, dtype=np.int64), np.array([7], dtype=np.int64)]
    for _ in range(30):
        k = int(rng.integers(1, 5000))
        span = int(2 ** rng.integers(1, 62))
        cases.append(rng.integers(-span, span, k).astype(np.int64))
        cases.append(rng.integers(0, 5, k).astype(np.int64))  # many ties
    cases.append(np.array([np.iinfo(np.int64).min, np.iinfo(np.int64).max, 0, -1], np.int64))
    for a in cases:
        np.testing.assert_array_equal(cloud_grid.argsort_int(a), np.argsort(a, kind="stable"))


def test_no_compilation_inside_update():
    """warm_up (at construction) compiles every kernel for the types update passes;
    a scan sequence must then add no signature (a first call costs seconds)."""
    CloudTracker()
    mods = (cloud_align, cloud_assign, cloud_grid, cloud_kalman, cloud_measure, cloud_nn,
            cloud_random)  # fmt: skip
    disp = {
        f"{m.__name__}.{k}": v for m in mods for k, v in vars(m).items() if hasattr(v, "signatures")
    }
    assert len(disp) > 15
    before = {k: len(v.signatures) for k, v in disp.items()}
    rng = np.random.default_rng(0)
    for n in (2, 3):
        tr = CloudTracker(dimension=n, voxel=0.05, icp_max_points=20, keep_points=1)
        for k in range(8):
            P = _boxes(rng, 0.1 * k, 800)[:, :n]
            tr.update(0.1 * k, P[::2] if k % 2 else P, sees=lambda p: p[:, 0] > -100)
            tr.estimate(0.1 * k)
    after = {k: len(v.signatures) for k, v in disp.items()}
    assert after == before


@pytest.mark.parametrize("held", [False, True])
def test_a_speed_gated_track_keeps_its_state_from_before_the_measurement(held):
    """A measurement refused by ``max_speed`` leaves the track's filters where the scan's
    prediction put them (exactly: the same arrays and time), a held track (unseen past
    max_silence, kept out of view) at its hold, not predicted to the scan time."""
    kw = dict(dimension=2, min_points=2, max_speed=5.0)
    if held:
        kw.update(max_silence=0.15, max_speed=2.0)
    arc = np.column_stack([np.linspace(0.0, 3.0, 61), np.zeros(61)])
    tr, want = CloudTracker(**kw), CloudTracker(**kw)  # the same scans: the same state
    for x in (tr, want):
        x.update(0.0, arc + [4.0, 0.0])
        x.update(0.1, arc + [4.02, 0.0])
        if held:
            x.update(0.4, np.zeros((0, 2)), sees=lambda p: np.zeros(len(p), bool))
    t = 0.5 if held else 0.2
    for w in want.tracks:
        w.predict(min(t, w.last_seen + want.cfg.max_silence), want.cfg)
    tr.update(t, arc + [5.3, 0.4])  # 1.3 m in 0.1 s (or 0.4 s)
    assert tr.stats["speed_gated"] == 1
    a, b = tr.tracks[0], want.tracks[0]
    assert a.t == b.t and a.hits == b.hits and a.last_seen == b.last_seen
    for x, y in ((a.kf.x, b.kf.x), (a.kf.P, b.kf.P), (a.yaw.x, b.yaw.x), (a.yaw.P, b.yaw.P)):
        np.testing.assert_array_equal(x, y)


def test_draws_from_the_trackers_generator_between_scans_are_seen_by_icp():
    """``tracker.rng`` is the generator ICP draws from: read after a scan it continues
    the scan's draws, and draws made from it between scans move ICP's subsets as they
    move the reference's."""
    rng = np.random.default_rng(5)
    cfg = CloudTrackerConfig(dimension=3, sigma=0.01, icp_max_points=20)
    a, b = CloudTracker(cfg), ref.ReferenceCloudTracker(cfg)
    for k in range(8):
        P = _boxes(rng, 0.1 * k, 800)
        assert _report(a.update(0.1 * k, P)) == _report(b.update(0.1 * k, P)), k
        _same(a, b, 0.1 * k)
        assert a.rng.bit_generator.state == b.rng.bit_generator.state
        if k % 3 == 1:
            np.testing.assert_array_equal(a.rng.integers(0, 100, 7), b.rng.integers(0, 100, 7))
    a.rng = np.random.default_rng(11)  # a new generator: the next draws are its own
    b.rng = np.random.default_rng(11)
    for k in range(8, 12):
        P = _boxes(rng, 0.1 * k, 800)
        assert _report(a.update(0.1 * k, P)) == _report(b.update(0.1 * k, P)), k
        _same(a, b, 0.1 * k)
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


@pytest.mark.parametrize("n", [2, 3])
def test_kept_segments_are_segment_without_the_small_clusters(n):
    rng = np.random.default_rng(n)
    P = np.concatenate([rng.uniform(0, 3, (300, n)), rng.uniform(5, 6, (3, n))])
    off = cloud_grid.neighbour_offsets(n)
    V, bounds, raw, cent, ext = cloud_grid.segment(P, 0.05, 0.25, off)
    for min_points in (1, 2, 4):
        Vk, lo, hi, ck, ek, clutter = cloud_grid.segment_kept(P, 0.05, 0.25, off, min_points)
        ks = np.flatnonzero(raw >= min_points)
        assert 0 < len(ks) and (min_points == 1 or len(ks) < len(raw))
        np.testing.assert_array_equal(Vk, V)
        np.testing.assert_array_equal(lo, bounds[ks])
        np.testing.assert_array_equal(hi, bounds[ks + 1])
        np.testing.assert_array_equal(ck, cent[ks])
        np.testing.assert_array_equal(ek, ext[ks])
        assert clutter == raw[raw < min_points].sum()


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_tracker_tracks_as_the_original(how):
    """A deep copy or a pickle round trip of a tracker continues as the original: the
    kernels update the filters through flat views of ``kf.x`` and ``yaw.x``, and a copy
    that copied the views as arrays of their own moved them, not the filters."""
    import copy
    import pickle

    rng = np.random.default_rng(4)
    a = CloudTracker(dimension=3, sigma=0.01)
    scans = [_boxes(rng, 0.1 * k, 800) for k in range(6)]
    for k in range(3):
        a.update(0.1 * k, scans[k])
    b = copy.deepcopy(a) if how == "deepcopy" else pickle.loads(pickle.dumps(a))
    for k in range(3, 6):
        a.update(0.1 * k, scans[k])
        b.update(0.1 * k, scans[k])
    _same(a, b, 0.55)
    for ta, tb in zip(a.tracks, b.tracks):
        np.testing.assert_array_equal(ta.kf.x, tb.kf.x)
        np.testing.assert_array_equal(ta.yaw.P, tb.yaw.P)
