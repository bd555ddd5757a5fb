"""Anonymous-cloud tracker: clusters, association, velocities, static background, unseen
parts kept, refusals counted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightvf.estimation.cloud import (
    CloudTracker,
    CloudTrackerConfig,
    cluster_cells,
    scan_to_world,
    sectors_to_points,
    voxel_downsample,
)
from flightvf.smooth_distance import smooth_distance


def _square(t, c0=(2.0, 0.0), v=(0.5, 0.2), w=0.0, side=0.8, k=16):
    """Surface points of a square (2-D), their outward normals and true velocities."""
    s = np.linspace(-side / 2, side / 2, k + 1)[:-1] + side / (2 * k)
    P, N = [], []
    for a, nrm in (((1, 0), (0, -1)), ((0, 1), (1, 0)), ((-1, 0), (0, 1)), ((0, -1), (-1, 0))):
        a, nrm = np.array(a, float), np.array(nrm, float)
        P.append(nrm * side / 2 + s[:, None] * a)
        N.append(np.tile(nrm, (k, 1)))
    P, N = np.concatenate(P), np.concatenate(N)
    psi = w * t
    R = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    c = np.asarray(c0) + np.asarray(v) * t
    Pw, Nw = c + P @ R.T, N @ R.T
    r = Pw - c
    V = np.asarray(v) + w * np.stack([-r[:, 1], r[:, 0]], axis=1)
    return Pw, Nw, V


def _visible(P, N, sensor=(0.0, 0.0)):
    return np.sum(N * (np.asarray(sensor) - P), axis=1) > 0


def _run(tracker, steps, rng, dt=0.1, sigma=0.005, dropout=0.2, **kw):
    errs = []
    for k in range(steps):
        t = k * dt
        P, N, V = _square(t, **kw)
        keep = _visible(P, N) & (rng.random(len(P)) >= dropout)
        tracker.update(t, P[keep] + sigma * rng.standard_normal((int(keep.sum()), 2)))
        if k >= steps // 2:
            e = tracker.estimate(t)
            c = np.array(kw.get("c0", (2.0, 0.0))) + np.array(kw.get("v", (0.5, 0.2))) * t
            r = e.points - c
            w = kw.get("w", 0.0)
            vt = np.array(kw.get("v", (0.5, 0.2))) + w * np.stack([-r[:, 1], r[:, 0]], axis=1)
            errs.append(np.mean(np.sum((e.velocities - vt) ** 2, axis=1)))
    return math.sqrt(float(np.mean(errs)))


def test_voxels_and_cells():
    P = np.array([[0.01, 0.01], [0.02, 0.03], [0.5, 0.5], [0.55, 0.52], [3.0, 3.0]])
    V, inv = voxel_downsample(P, 0.05)
    assert len(V) == 4 and inv[0] == inv[1]
    assert np.allclose(V[inv[0]], [0.015, 0.02])
    lab, m = cluster_cells(P, 0.3)
    assert m == 2  # corner-touching cells (0,0)-(1,1) join; the far point is alone
    assert lab[0] == lab[1] == lab[2] == lab[3] and lab[4] != lab[0]
    lab, m = cluster_cells(P, 0.1)
    assert m == 3


def test_translating_square_velocity_from_anonymous_partial_scans():
    rng = np.random.default_rng(1)
    tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.005, q=0.3, yaw_rate=False))
    rmse = _run(tr, 80, rng)
    assert len(tr.tracks) == 1
    assert np.allclose(tr.tracks[0].v, [0.5, 0.2], atol=0.06)
    assert rmse < 0.08
    assert tr.stats["created"] == 1 and tr.stats["matched"] == 79


def test_rotating_square_gets_its_yaw_rate_and_point_velocities():
    rng = np.random.default_rng(2)
    cfg = CloudTrackerConfig(dimension=2, sigma=0.01, q=0.3, q_yaw=0.05, sigma_yaw=0.01)
    tr = CloudTracker(cfg)
    rmse = _run(tr, 100, rng, w=1.0)
    assert tr.tracks[0].yaw_observable
    assert abs(tr.tracks[0].omega - 1.0) < 0.15
    # without the yaw rate the corners' velocities (|ω r| up to 0.57 m/s) are missed
    tr0 = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.01, q=0.3, yaw_rate=False))
    rmse0 = _run(tr0, 100, np.random.default_rng(2), w=1.0)
    assert rmse < 0.2 and rmse < 0.6 * rmse0


def test_round_object_has_no_yaw_rate():
    rng = np.random.default_rng(3)
    tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.005))
    a = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    for k in range(30):
        t = 0.1 * k
        c = np.array([2.0 + 0.4 * t, 0.0])
        P = c + 0.3 * np.stack([np.cos(a), np.sin(a)], axis=1)
        vis = np.cos(a) < 0  # the near half
        tr.update(t, P[vis] + 0.003 * rng.standard_normal((int(vis.sum()), 2)))
    (track,) = tr.tracks
    assert not track.yaw_observable and track.omega == 0.0
    e = tr.estimate(3.0)
    assert np.allclose(e.velocities, [0.4, 0.0], atol=0.08)


def test_static_background_is_exactly_static():
    rng = np.random.default_rng(4)
    wall = np.stack([np.full(80, 3.0), np.linspace(-2, 2, 80)], axis=1)
    tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.01, q=0.1))
    for k in range(30):
        keep = rng.random(80) > 0.2
        tr.update(0.1 * k, wall[keep] + 0.01 * rng.standard_normal((int(keep.sum()), 2)))
    e = tr.estimate(3.0)
    assert len(tr.tracks) == 1 and tr.tracks[0].is_static(tr.cfg)
    assert np.all(e.velocities == 0.0)


def test_unseen_parts_are_kept_so_D_h_does_not_grow():
    """A scan that misses half the obstacle: the reported points still contain the
    missing half (for keep_points s), so D^h at any query point does not increase."""
    tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.005, keep_points=0.5))
    P, N, _ = _square(0.0, v=(0.0, 0.0))
    for k in range(5):
        tr.update(0.1 * k, P)
    full = tr.estimate(0.4).points
    half = P[P[:, 1] > 0.0]
    tr.update(0.5, half)
    e = tr.estimate(0.5)
    queries = np.array([[2.0, -1.0], [1.0, -0.3], [3.0, -0.6], [2.0, 1.0]])
    for q in queries:
        d_full = smooth_distance(q, full, 0.2).D_h
        d_now = smooth_distance(q, e.points, 0.2).D_h
        d_scan = smooth_distance(q, voxel_downsample(half, tr.cfg.voxel)[0], 0.2).D_h
        assert d_now <= d_full + 1e-3  # nothing lost
        assert d_now <= d_scan + 1e-9  # a superset of what is seen now
    # after keep_points without seeing that half it goes
    for k in range(6, 14):
        tr.update(0.1 * k, half)
    assert tr.estimate(1.3).points[:, 1].min() > -0.1


def test_two_objects_crossing_keep_their_identities_and_velocities():
    rng = np.random.default_rng(5)
    tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.005, yaw_rate=False))
    a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circ = 0.15 * np.stack([np.cos(a), np.sin(a)], axis=1)
    for k in range(40):
        t = 0.1 * k
        c1 = np.array([-2.0 + 1.0 * t, 0.5])
        c2 = np.array([2.0 - 1.0 * t, -0.5])
        P = np.concatenate([c1 + circ, c2 + circ])
        keep = rng.random(len(P)) > 0.2
        tr.update(t, P[keep])
    assert len(tr.tracks) == 2
    v = sorted(tuple(np.round(x.v, 1)) for x in tr.tracks)
    assert np.allclose(v, [(-1.0, 0.0), (1.0, 0.0)], atol=0.1)


def test_refusals_are_counted_and_change_nothing():
    tr = CloudTracker(CloudTrackerConfig(dimension=2, min_points=3))
    P, _, _ = _square(0.0)
    tr.update(1.0, P)
    x = tr.tracks[0].kf.x.copy()
    bad = P.copy()
    bad[0] = np.nan
    bad[1] = [1e9, 0.0]
    rep = tr.update(0.5, P)  # older
    assert rep.rejected == {"out_of_order": len(P)}
    rep = tr.update(1.0, P)
    assert rep.rejected == {"duplicate_timestamp": len(P)}
    rep = tr.update(float("nan"), P)
    assert rep.rejected == {"non_finite_time": len(P)}
    assert np.array_equal(tr.tracks[0].kf.x, x)
    rep = tr.update(1.1, np.concatenate([bad, [[10.0, 10.0]]]))  # + a lone clutter return
    assert rep.rejected["non_finite"] == 1 and rep.rejected["out_of_range"] == 1
    assert rep.rejected["clutter"] == 1
    s = tr.stats
    assert s["out_of_order"] == s["duplicate_timestamp"] == len(P)
    with pytest.raises(ValueError, match="voxel"):
        CloudTrackerConfig(voxel=1.0, cluster_distance=0.2)
    with pytest.raises(ValueError, match="dimension"):
        CloudTrackerConfig(dimension=4)
    for bad in (-0.5, math.nan):
        with pytest.raises(ValueError, match="realign_threshold"):
            CloudTrackerConfig(realign_threshold=bad)


def test_gated_jump_starts_a_new_track_and_is_counted():
    tr = CloudTracker(CloudTrackerConfig(dimension=2, sigma=0.005, yaw_rate=False))
    P, _, _ = _square(0.0, v=(0.0, 0.0))
    for k in range(10):
        tr.update(0.1 * k, P)
    rep = tr.update(1.0, P + [1.5, 0.0])  # 1.5 m in 0.1 s: not the same object
    assert rep.created and rep.rejected.get("gated") == 1


def test_scan_to_world_and_sectors():
    q = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])  # yaw 90°
    W = scan_to_world(np.array([[1.0, 0.0, 0.0]]), np.array([1.0, 2.0, 3.0]), q)
    assert np.allclose(W, [[1.0, 3.0, 3.0]])
    d = np.full(72, 801)
    d[0] = 100  # 1 m straight ahead
    d[18] = 200  # 2 m at 90° clockwise = to the right
    d[5] = 0xFFFF  # unknown
    d[6] = 3  # below min_distance
    xy = sectors_to_points(d, 5.0, 0.0, 5, 800)
    assert np.allclose(xy, [[1.0, 0.0], [0.0, -2.0]], atol=1e-12)


def test_estimate_cost_and_shape_for_a_large_cloud():
    rng = np.random.default_rng(6)
    tr = CloudTracker(CloudTrackerConfig(dimension=3))
    P = rng.uniform(-1, 1, (2000, 3)) * [0.2, 0.2, 0.2] + [2.0, 0.0, 1.0]
    tr.update(0.0, P)
    tr.update(0.1, P + [0.01, 0.0, 0.0])
    e = tr.estimate(0.1, with_cov=True)
    assert e.points.shape == e.velocities.shape and e.cov.shape == (len(e.points), 6, 6)
    assert np.all(np.isfinite(e.velocities))


def test_out_of_view_track_is_kept_and_held_a_missed_one_is_dropped():
    P, _, _ = _square(0.0, v=(0.0, 0.0))
    cfg = CloudTrackerConfig(dimension=2, sigma=0.005, max_silence=0.3, max_unseen=2.0)
    for sees in (lambda W: np.zeros(len(W), dtype=bool), lambda W: np.ones(len(W), dtype=bool)):
        tr = CloudTracker(cfg)
        for k in range(5):
            tr.update(0.1 * k, P + [0.05 * k, 0.0])  # 0.5 m/s
        for k in range(5, 20):
            tr.update(0.1 * k, np.zeros((0, 2)), sees=sees)
        e = tr.estimate(1.9)
        if sees(P)[0]:
            assert len(tr.tracks) == 0  # looked and saw nothing: gone after max_silence
        else:
            assert len(tr.tracks) == 1  # looked elsewhere: kept
            # extrapolated for max_silence (0.3 s at 0.5 m/s), then held
            x_last = P[:, 0].mean() + 0.2
            assert abs(e.points[:, 0].mean() - (x_last + 0.15)) < 0.05
    tr.update(4.0, np.zeros((0, 2)), sees=lambda W: np.zeros(len(W), dtype=bool))
    assert tr.stats["dropped"] >= 1


def _lattice_scan(origin, center, half, n_az=360, elevation=(-5.0, 40.0), n_el=32):
    """A fixed beam lattice (lidar, 1° azimuth × n_el rows) cast on an axis-aligned box."""
    az = np.radians(np.arange(n_az) * 360.0 / n_az)
    A, E = np.meshgrid(az, np.radians(np.linspace(*elevation, n_el)))
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (center - half - origin) / d, (center + half - origin) / d
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (near <= far) & (near > 0)
    return origin + near[hit, None] * d[hit]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_face_on_a_fixed_beam_lattice_does_not_alias_into_a_sliding_velocity(seed):
    """A static sensor's beams hit a vertical face at the same points every scan: a
    shift by one beam column (1° at 3 m = 5.2 cm per 0.1 s scan) fits the face as well
    as no shift. The vehicle's pose jitter (0.11° yaw, 2 mm, as measured in SITL) once
    locked the track onto that alias, a cube bobbing vertically got 0.5-1 m/s sideways
    and its kept points smeared 0.3 m along the face (paper-3d-dynamic over MAVLink)."""
    rng = np.random.default_rng(seed)
    tr = CloudTracker(sigma=0.01, q=0.5)
    o = np.array([-2.2, -0.3, 0.1])
    times = [0.1, *(np.arange(19, 110) / 10.0)]  # one scan, then a gap (SITL start-up)
    for t in times:
        P = _lattice_scan(o, np.array([1.0, 0.0, 1.0 + 0.5 * math.sin(t / 4)]), 0.2)
        a = math.radians(rng.normal(0.0, 0.11))
        R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        P = o + (P - o) @ R.T + rng.normal(0.0, 0.002, 3)
        tr.update(t, P[P[:, 2] > 0.15])
    t = times[-1]
    c = np.array([1.0, 0.0, 1.0 + 0.5 * math.sin(t / 4)])
    e = tr.estimate(t)
    on = np.max(np.abs(e.points - c) - 0.2, axis=1) < 0.1  # inside or within 0.1 m
    assert len(tr.tracks) == 1 and on.mean() > 0.9, on.mean()
    # along the face (y) the cube does not move; before the fix -0.56 and -1.07 m/s.
    # (x and z still carry the view's re-sampling error, up to 0.13 m/s: not this bug.)
    assert abs(float(e.velocities[:, 1].mean())) < 0.1, e.velocities.mean(axis=0)


@pytest.mark.parametrize("reference", [False, True])
def test_peak_tracks_tells_reacquisition_from_ghosts(reference):
    """``created`` counts a track lost and found again (an obstacle leaving the sensor's
    reach, re-acquired later) like a ghost; ``peak_tracks``, the most tracks alive after
    any scan, does not: one obstacle, lost twice, is 3 created and a peak of 1."""
    from flightvf.estimation.cloud_reference import ReferenceCloudTracker

    cls = ReferenceCloudTracker if reference else CloudTracker
    tr = cls(CloudTrackerConfig(dimension=2, sigma=0.005, max_silence=0.5, yaw_rate=False))
    for k in range(60):
        t = 0.1 * k
        if 15 <= k % 30 < 25:  # 1 s unseen, twice
            tr.update(t, np.zeros((0, 2)))
            continue
        P, N, _ = _square(t, v=(0.2, 0.0))
        tr.update(t, P[_visible(P, N)])
    assert tr.stats["created"] == 3 and tr.stats["dropped"] == 2, tr.stats
    assert tr.stats["peak_tracks"] == 1, tr.stats
    # a second obstacle alive beside it is a second track at once
    P, N, _ = _square(6.0, v=(0.2, 0.0))
    Q, M, _ = _square(6.0, c0=(-2.0, 3.0), v=(0.0, 0.0))
    tr.update(6.0, np.concatenate([P[_visible(P, N)], Q[_visible(Q, M)]]))
    assert tr.stats["peak_tracks"] == 2, tr.stats
