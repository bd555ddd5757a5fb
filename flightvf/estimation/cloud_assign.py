"""Gating costs of clusters against tracks, compiled: step 4 of :mod:`.cloud`.

The cost of cluster j for track i is the squared Mahalanobis distance of the
centroid innovation e = c_j − (p_i + R(ψ_i) o_i) (o_i the track's last centroid
offset), d² = eᵀ S⁻¹ e with S = P_pp + (s² + σ²) I, s = gate_floor + max(extent_j,
extent_i)/3: a centroid moves with what is seen, by up to a third of the object.
Pairs beyond the χ²_n gate are impossible (cost inf); those of them whose centroids
are still within 2 (extent_j + extent_i + cluster_distance) are *near* (a cluster
that would have been this track's but for the gate: counted as ``gated``). The
reference evaluates the T × C pairs with one ``np.linalg.solve`` each; here they are
one loop (S is at most 3 × 3, solved by Cholesky: it is symmetric positive definite).
"""

from __future__ import annotations

import math

import numpy as np

from . import cloud_nn
from ._numba import jit

__all__ = ["gate_costs", "track_gate_costs", "fragment_distance", "fragment_owners"]


@jit
def _mahalanobis2(S, e):
    """eᵀ S⁻¹ e for a symmetric positive definite S (n ≤ 3), by Cholesky S = L Lᵀ."""
    n = e.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(s) if s > 0 else 0.0
            else:
                L[i, j] = s / L[j, j]
    y = np.zeros(n)  # L y = e: d² = |y|²
    d2 = 0.0
    for i in range(n):
        s = e[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
        d2 += y[i] * y[i]
    return d2


@jit
def gate_costs(pc, Ppp, ext_t, cent, ext_c, gate_floor, sigma2, gate, cluster_distance):
    """(cost (T, C) with inf outside the gate, near (T, C) bool) for tracks' predicted
    centroids pc (T, n), position covariances Ppp (T, n, n) and extents ext_t (T,)
    against clusters' centroids cent (C, n) and extents ext_c (C,)."""
    T, n = pc.shape
    C = cent.shape[0]
    cost = np.full((T, C), math.inf)
    near = np.zeros((T, C), dtype=np.bool_)
    S = np.empty((n, n))
    e = np.empty(n)
    for i in range(T):
        for j in range(C):
            s = gate_floor + max(ext_c[j], ext_t[i]) / 3.0
            for a in range(n):
                e[a] = cent[j, a] - pc[i, a]
                for b in range(n):
                    S[a, b] = Ppp[i, a, b]
                S[a, a] += s * s + sigma2
            d2 = _mahalanobis2(S, e)
            if d2 <= gate:
                cost[i, j] = d2
            elif math.sqrt(np.sum(e * e)) < 2.0 * (ext_c[j] + ext_t[i] + cluster_distance):
                near[i, j] = True
    return cost, near


@jit
def fragment_distance(Vj, rel, p, psi, gap, cell):
    """min |o − v| over a track's points o = p + R(ψ) rel and a cluster's points v, if
    below ``gap`` (else inf): the fragment test. Computed in the track's frame,
    R(ψ)ᵀ(v − p) against rel (a rigid motion keeps distances), so the track's points
    are never moved; a cluster whose box is ``gap`` or more from the model's box is
    answered without a grid (edge ``cell`` ≥ gap)."""
    n = rel.shape[1]
    if Vj.shape[0] == 0 or rel.shape[0] == 0:
        return math.inf
    c, s = math.cos(psi), math.sin(psi)
    U = np.empty((Vj.shape[0], n))
    for i in range(Vj.shape[0]):
        u0, u1 = Vj[i, 0] - p[0], Vj[i, 1] - p[1]
        U[i, 0] = c * u0 + s * u1
        U[i, 1] = -s * u0 + c * u1
        for j in range(2, n):
            U[i, j] = Vj[i, j] - p[j]
    sep = 0.0  # the boxes' gap bounds the points' distance from below
    for j in range(n):
        alo, ahi, blo, bhi = math.inf, -math.inf, math.inf, -math.inf
        for i in range(rel.shape[0]):
            alo = min(alo, rel[i, j])
            ahi = max(ahi, rel[i, j])
        for i in range(U.shape[0]):
            blo = min(blo, U[i, j])
            bhi = max(bhi, U[i, j])
        g = max(max(alo - bhi, blo - ahi), 0.0)
        sep += g * g
    if math.sqrt(sep) >= gap:
        return math.inf
    return cloud_nn.min_distance_grid(U, cloud_nn.build(rel, cell), gap)


@jit
def track_gate_costs(X, Pf, psi, o, ext_t, cent, ext_c, gate_floor, sigma2, gate, cluster_distance):
    """:func:`gate_costs` from the tracks' stacked filter states X (T, 2n, 1), Pf (T, 2n,
    2n), yaws ψ (T,) and centroid offsets o (T, n): the predicted centroids
    p + R(ψ) o and the position blocks of P are formed here, not by some ten numpy
    calls per scan."""
    T = X.shape[0]
    n = o.shape[1]
    pc = np.empty((T, n))
    Ppp = np.empty((T, n, n))
    for i in range(T):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        pc[i, 0] = X[i, 0, 0] + (c * o[i, 0] - s * o[i, 1])
        pc[i, 1] = X[i, 1, 0] + (s * o[i, 0] + c * o[i, 1])
        for a in range(2, n):
            pc[i, a] = X[i, a, 0] + o[i, a]
        for a in range(n):
            for b in range(n):
                Ppp[i, a, b] = Pf[i, a, b]
    return gate_costs(pc, Ppp, ext_t, cent, ext_c, gate_floor, sigma2, gate, cluster_distance)


@jit
def fragment_owners(V, lo, hi, todo, rel, rel_lo, rel_hi, p, psi, gap0):
    """For each cluster j of ``todo`` (rows lo[j]:hi[j] of V) the nearest of the tracks
    (model rows rel_lo[i]:rel_hi[i] of rel, position p[i], yaw ψ[i]) closer than gap0,
    the first on ties, or -1: :func:`fragment_distance` over all the pairs in one call
    (a call per pair from Python cost more than most pairs' test)."""
    out = np.full(todo.shape[0], -1, dtype=np.int64)
    for a in range(todo.shape[0]):
        j = todo[a]
        gap = gap0
        for i in range(rel_lo.shape[0]):
            d = fragment_distance(
                V[lo[j] : hi[j]], rel[rel_lo[i] : rel_hi[i]], p[i], psi[i], gap, gap0
            )
            if d < gap:
                out[a] = i
                gap = d
    return out
