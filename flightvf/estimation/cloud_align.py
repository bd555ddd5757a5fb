"""A track's motion from its model points and a new cluster, compiled: step 5 of :mod:`.cloud`.

Each function is the numpy reference's (:mod:`.cloud_reference`, the methods of the
same names) as one compiled loop, with the grid of :mod:`.cloud_nn` in place of
``cKDTree``:

* :func:`icp`: trimmed point-to-point ICP in translation and yaw about the
  vertical (one partner per model point, trimmed at 3 × the median distance);
* :func:`fit_costs`: the two-sided truncated chamfer cost of two candidate motions,
  sharing the grid of the new cluster; :func:`second_start_wins` the alias re-start's
  test on them (f₂ < f₁ / 2), which stops summing f₂ once it cannot get under;
* :func:`is_round`: is the horizontal outline a circle (Kasa fit);
* :func:`update_model`: the new points into the track's frame, merged with the old
  ones in the voxels they do not occupy, re-anchored at the centroid, trimmed to
  ``keep_points`` seconds.

Points are (N, 2) or (N, 3) (x, y[, z], z up); rotations are about z. The random
subsets that ICP works on are drawn by the caller (with the tracker's generator,
in the reference's order), so the kernels are deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from . import cloud_nn
from ._numba import jit
from .cloud_grid import _cells, _find_or_add, _lookup, _table

__all__ = [
    "icp",
    "icp_drawn",
    "first_draws",
    "fit_costs",
    "second_start_wins",
    "is_round",
    "update_model",
    "rotate_points",
]


@jit
def rotate_points(X, c, psi, t):
    """R(ψ)(X − c) + c + t for each row (R about z; z, if any, only shifted)."""
    N, n = X.shape
    cs, sn = math.cos(psi), math.sin(psi)
    out = np.empty((N, n))
    for i in range(N):
        u0, u1 = X[i, 0] - c[0], X[i, 1] - c[1]
        out[i, 0] = cs * u0 - sn * u1 + c[0] + t[0]
        out[i, 1] = sn * u0 + cs * u1 + c[1] + t[1]
        for j in range(2, n):
            out[i, j] = X[i, j] + t[j]
    return out


@jit
def first_draws(ids, n):
    """For draws ``ids`` (m,) from range(n): per draw, the position of the first draw of
    the same index (its own position if it is the first)."""
    first = np.full(n, -1, dtype=np.int64)
    out = np.empty(ids.shape[0], dtype=np.int64)
    for k in range(ids.shape[0]):
        j = ids[k]
        if first[j] < 0:
            first[j] = k
        out[k] = first[j]
    return out


@jit
def icp(src, dst, c, with_yaw, init, iterations, voxel):
    """Align src (the model at the predicted pose) to dst (the new cluster) about c:
    dst ≈ R(δψ)(src − c) + c + δt, from δt = ``init``. Returns (δt, δψ, ok).

    Each iteration moves dst back by the estimate, pairs each measurement with its
    nearest model point, keeps for each model point only its nearest measurement (a
    face seen for the first time has no partner in the model and must not drag the
    fit), trims at max(3 × median, 1.5 voxels) and solves the 2-D Procrustes problem
    in closed form; it stops when the step is below 1e-5 or fewer than 3 pairs remain."""
    return icp_drawn(
        src, np.arange(src.shape[0]), dst, np.arange(dst.shape[0]), c, with_yaw, init,
        iterations, voxel,
    )  # fmt: skip


@jit
def icp_drawn(src, src_first, dst, dst_first, c, with_yaw, init, iterations, voxel):
    """:func:`icp` on rows drawn with replacement: ``src_first[k]`` is the first row
    drawn as the same point as row k (:func:`first_draws`), and likewise for dst.

    A repeated query has the same nearest point, and a repeated model point is never
    the answer before its first copy (the grid keeps rows of a cell in row order and
    takes a later point only if strictly closer), so each distinct point is searched
    for once and put in the grid once: with 150 of ~170 voxels and 300 of ~490 model
    points drawn, a third of the queries and a quarter of the grid were repeats. The
    grid has the cell edge the grid of all rows would have; the answers, and so the
    pairs and the motion, are :func:`icp`'s on all rows, bit for bit."""
    n = src.shape[1]
    Ns, Nd = src.shape[0], dst.shape[0]
    dt_ = init.copy()
    dpsi = 0.0
    ok = False
    if Ns < 3 or Nd < 3 or iterations == 0:
        return np.zeros(n), 0.0, False
    nsu = 0
    for k in range(Ns):
        nsu += src_first[k] == k
    su = np.empty(nsu, dtype=np.int64)
    nsu = 0
    for k in range(Ns):
        if src_first[k] == k:
            su[nsu] = k
            nsu += 1
    # (coarser if the model is sparse: cells <= rows)
    grid = cloud_nn.build_limit(src[su], voxel, max(Ns, 64))
    gperm = grid[5]
    for k in range(nsu):  # grid positions -> the first row of each point
        gperm[k] = su[gperm[k]]
    slot = np.empty(Nd, dtype=np.int64)  # the distinct query of each row
    du = np.empty(Nd, dtype=np.int64)
    ndu = 0
    for i in range(Nd):
        if dst_first[i] == i:
            slot[i] = ndu
            du[ndu] = i
            ndu += 1
        else:
            slot[i] = slot[dst_first[i]]
    dist_u = np.empty(ndu)
    idx_u = np.empty(ndu, dtype=np.int64)
    hints = np.full(ndu, -1, dtype=np.int64)  # last iteration's partners: first guesses
    lb = np.zeros(ndu)  # and bounds on the distance to any other model point
    prev = np.zeros((ndu, n))
    back = np.empty((ndu, n))
    dist = np.empty(Nd)
    idx = np.empty(Nd, dtype=np.int64)
    owner = np.empty(Ns, dtype=np.int64)
    sel = np.empty(Nd)
    for _ in range(iterations):
        # dst moved back by the estimate: R(−δψ)(dst − c − δt) + c
        cs, sn = math.cos(dpsi), math.sin(dpsi)
        for u in range(ndu):
            i = du[u]
            u0 = dst[i, 0] - c[0] - dt_[0]
            u1 = dst[i, 1] - c[1] - dt_[1]
            back[u, 0] = cs * u0 + sn * u1 + c[0]
            back[u, 1] = -sn * u0 + cs * u1 + c[1]
            for j in range(2, n):
                back[u, j] = dst[i, j] - dt_[j]
        cloud_nn.nearest_all_hinted(grid, back, dist_u, idx_u, hints, lb, prev)
        for i in range(Nd):
            dist[i] = dist_u[slot[i]]
            idx[i] = idx_u[slot[i]]
        owner[:] = -1
        for i in range(Nd):  # nearest measurement per model point, the first on ties
            o = owner[idx[i]]
            if o < 0 or dist[i] < dist[o]:
                owner[idx[i]] = i
        m = 0
        for i in range(Nd):
            if owner[idx[i]] == i:
                sel[m] = dist[i]
                m += 1
        lim = max(3.0 * np.median(sel[:m]), 1.5 * voxel)
        am = np.zeros(n)
        bm = np.zeros(n)
        use = 0
        for i in range(Nd):
            if owner[idx[i]] == i and dist[i] <= lim:
                use += 1
                for j in range(n):
                    am[j] += src[idx[i], j] - c[j]
                    bm[j] += dst[i, j] - c[j]
        if use < 3:
            break
        am /= use
        bm /= use
        new_psi = 0.0
        if with_yaw:
            num = 0.0
            den = 0.0
            for i in range(Nd):
                if owner[idx[i]] == i and dist[i] <= lim:
                    a0 = src[idx[i], 0] - c[0] - am[0]
                    a1 = src[idx[i], 1] - c[1] - am[1]
                    b0 = dst[i, 0] - c[0] - bm[0]
                    b1 = dst[i, 1] - c[1] - bm[1]
                    num += a0 * b1 - a1 * b0
                    den += a0 * b0 + a1 * b1
            new_psi = math.atan2(num, den)
        cs, sn = math.cos(new_psi), math.sin(new_psi)
        new_t = bm.copy()  # bm − R(new ψ) am
        new_t[0] -= cs * am[0] - sn * am[1]
        new_t[1] -= sn * am[0] + cs * am[1]
        for j in range(2, n):
            new_t[j] -= am[j]
        e = 0.0
        for j in range(n):
            e += (new_t[j] - dt_[j]) ** 2
        step = abs(new_psi - dpsi) + math.sqrt(e)
        dpsi = new_psi
        dt_ = new_t
        ok = True
        if step < 1e-5:
            break
    return dt_, dpsi, ok


@jit
def _chamfer_side(grid, X, c, psi, t, tau, base, stop):
    """base + mean over the rows x of X of min(d, τ)², d the distance from
    R(ψ)(x − c) + c + t (as :func:`rotate_points` computes it) to the nearest point of
    ``grid``, summed in row order. Returns (value, complete).

    The sum stops as soon as the value reaches ``stop``: its terms are non-negative and
    rounding is monotone, so adding the rest could only keep it there (the returned
    value is then a lower bound and ``complete`` False)."""
    N, n = X.shape
    cs, sn = math.cos(psi), math.sin(psi)
    s = 0.0
    for i in range(N):
        u0, u1 = X[i, 0] - c[0], X[i, 1] - c[1]
        q0 = cs * u0 - sn * u1 + c[0] + t[0]
        q1 = sn * u0 + cs * u1 + c[1] + t[1]
        q2 = X[i, 2] + t[2] if n > 2 else 0.0
        d = math.sqrt(cloud_nn.nearest_within(grid, q0, q1, q2, tau))
        s += min(d, tau) ** 2
        if base + s / N >= stop:
            return base + s / N, False
    return base + s / N, True


@jit
def fit_costs(src, dst, c, dt1, psi1, dt2, psi2, tau):
    """Two-sided truncated chamfer cost of src moved by (δt₁, δψ₁) and by (δt₂, δψ₂)
    about c against dst: mean min(d, τ)² from each set to the other, summed. Points
    left without a partner on either side count (unlike ICP's trimmed pairing), which
    is what tells a beam-lattice alias from the true shift. inf for an empty set.

    A rigid motion T keeps distances, |T s − d| = |s − T⁻¹ d|: the dst → moved side is
    computed as T⁻¹ dst → src, so two grids (src's and dst's) serve both candidates.
    Only distances below τ matter (the rest count τ²): each query scans the cells of
    its cube ± τ (:func:`.cloud_nn.nearest_within`), on grids of edge τ."""
    if src.shape[0] == 0 or dst.shape[0] == 0:
        return math.inf, math.inf
    g_dst = cloud_nn.build(dst, tau)
    g_src = cloud_nn.build(src, tau)
    out = np.empty(2)
    for k in range(2):
        dt_, psi = (dt1, psi1) if k == 0 else (dt2, psi2)
        a, _ = _chamfer_side(g_dst, src, c, psi, dt_, tau, 0.0, math.inf)
        # T⁻¹ dst = R(−ψ)(dst − c − δt) + c
        out[k], _ = _chamfer_side(g_src, dst, c + dt_, -psi, -dt_, tau, a, math.inf)
    return out[0], out[1]


@jit
def second_start_wins(src, dst, c, dt1, psi1, dt2, psi2, tau):
    """:func:`fit_costs`' f₂ < f₁ / 2 (the alias re-start's test), with f₂ summed only
    until it reaches f₁ / 2: a second start that converged to the first one's motion
    (f₂ ≈ f₁, the usual case) is refused after about half of its cost. The decision
    is the full comparison's, bit for bit (see :func:`_chamfer_side`)."""
    if src.shape[0] == 0 or dst.shape[0] == 0:
        return False  # inf < inf / 2 is false
    g_dst = cloud_nn.build(dst, tau)
    g_src = cloud_nn.build(src, tau)
    a, _ = _chamfer_side(g_dst, src, c, psi1, dt1, tau, 0.0, math.inf)
    f1, _ = _chamfer_side(g_src, dst, c + dt1, -psi1, -dt1, tau, a, math.inf)
    stop = 0.5 * f1
    a, complete = _chamfer_side(g_dst, src, c, psi2, dt2, tau, 0.0, stop)
    if not complete:
        return False
    f2, complete = _chamfer_side(g_src, dst, c + dt2, -psi2, -dt2, tau, a, stop)
    return complete and f2 < stop


@jit
def is_round(rel, V, p, psi, tol):
    """Is the horizontal outline of the model (rel, track frame) and the new cluster V
    (world, brought to the track frame by p, ψ) a circle? Kasa fit x² + y² = 2ax + 2by
    + c in the least-squares sense, round if the RMS radial residual is below
    ``tol`` × r. Fewer than 5 points: round (too few to see a shape).

    Solved on coordinates centred at their mean (the fit is translation-equivariant)
    through the 3 × 3 normal equations, by a least-squares solve so that a degenerate
    outline (collinear points) gets the minimum-norm solution as ``lstsq`` on the rows."""
    N = rel.shape[0] + V.shape[0]
    if N < 5:
        return True
    cs, sn = math.cos(psi), math.sin(psi)
    X = np.empty((N, 2))
    for i in range(rel.shape[0]):
        X[i, 0] = rel[i, 0]
        X[i, 1] = rel[i, 1]
    k = rel.shape[0]
    for i in range(V.shape[0]):  # R(ψ)ᵀ (o − p)
        u0, u1 = V[i, 0] - p[0], V[i, 1] - p[1]
        X[k + i, 0] = cs * u0 + sn * u1
        X[k + i, 1] = -sn * u0 + cs * u1
    mx = 0.0
    my = 0.0
    for i in range(N):
        mx += X[i, 0]
        my += X[i, 1]
    mx /= N
    my /= N
    M = np.zeros((3, 3))
    r = np.zeros(3)
    for i in range(N):
        x, y = X[i, 0] - mx, X[i, 1] - my
        a = (2.0 * x, 2.0 * y, 1.0)
        b = x * x + y * y
        for u in range(3):
            r[u] += a[u] * b
            for w in range(3):
                M[u, w] += a[u] * a[w]
    sol = np.linalg.lstsq(M, r.reshape(3, 1))[0][:, 0]
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if not r2 > 0:
        return False
    rad = math.sqrt(r2)
    s = 0.0
    for i in range(N):
        e = math.sqrt((X[i, 0] - mx - sol[0]) ** 2 + (X[i, 1] - my - sol[1]) ** 2) - rad
        s += e * e
    return math.sqrt(s / N) < tol * rad


@jit
def update_model(V, p, psi, rel, rel_t, t, voxel, horizon):
    """The track's model after a measurement at t with pose (p, ψ) and cluster V.

    New points rel_new = R(ψ)ᵀ(V − p) are all kept (the scan's points are reported
    exactly as seen); an old point stays only if its voxel (edge ``voxel``, in the
    track frame) holds no new point. The reference point is moved to the merged
    model's centroid m (the caller moves p by R(ψ) m: the same rigid motion,
    re-parametrised, so yaw errors do not couple into translation), and points
    older than ``horizon`` are then dropped. Returns (rel, rel_t, m, centroid
    offset of the new points, extent of the new points about their centroid)."""
    n = V.shape[1]
    Nn, No = V.shape[0], rel.shape[0]
    cs, sn = math.cos(psi), math.sin(psi)
    allp = np.empty((Nn + No, n))
    for i in range(Nn):
        u0, u1 = V[i, 0] - p[0], V[i, 1] - p[1]
        allp[i, 0] = cs * u0 + sn * u1
        allp[i, 1] = -sn * u0 + cs * u1
        for j in range(2, n):
            allp[i, j] = V[i, j] - p[j]
    for i in range(No):
        for j in range(n):
            allp[Nn + i, j] = rel[i, j]
    cent = np.zeros(n)
    for i in range(Nn):
        for j in range(n):
            cent[j] += allp[i, j]
    cent /= max(Nn, 1)
    ext = 0.0  # (scalar loops: a row expression would allocate per point)
    for i in range(Nn):
        e = 0.0
        for j in range(n):
            e += (allp[i, j] - cent[j]) ** 2
        ext = max(ext, e)
    keep = np.ones(Nn + No, dtype=np.bool_)
    if No:
        key, _ = _cells(allp, voxel, 0)
        # keys are offsets from the box's low corner (either path keeps the same points)
        kmin, kmax = key.min(), key.max()
        if kmin >= 0 and kmax < 8 * (Nn + No) + 64:
            # a compact track (the usual case): a dense occupancy array of its box
            occ = np.zeros(kmax + 1, dtype=np.bool_)
            for i in range(Nn):
                occ[key[i]] = True
            for i in range(Nn, Nn + No):
                keep[i] = not occ[key[i]]
        else:  # a long wall: a hash set of the new points' cells
            tk, tv = _table(Nn)
            for i in range(Nn):
                _find_or_add(tk, tv, key[i], i)
            for i in range(Nn, Nn + No):
                keep[i] = _lookup(tk, tv, key[i]) < 0
    m = np.zeros(n)
    cnt = 0
    for i in range(Nn + No):
        if keep[i]:
            for j in range(n):
                m[j] += allp[i, j]
            cnt += 1
    m /= max(cnt, 1)
    cut = t - horizon - 1e-9
    out = 0
    for i in range(Nn + No):
        ti = t if i < Nn else rel_t[i - Nn]
        if keep[i] and ti >= cut:
            out += 1
    new_rel = np.empty((out, n))
    new_t = np.empty(out)
    k = 0
    for i in range(Nn + No):
        ti = t if i < Nn else rel_t[i - Nn]
        if keep[i] and ti >= cut:
            for j in range(n):
                new_rel[k, j] = allp[i, j] - m[j]
            new_t[k] = ti
            k += 1
    return new_rel, new_t, m, cent - m, math.sqrt(ext)
