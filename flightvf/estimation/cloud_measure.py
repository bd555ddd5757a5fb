"""One matched track measured by its new cluster, in one compiled call: steps 5–6 of :mod:`.cloud`.

The sequence is the reference's ``_measure`` (:mod:`.cloud_reference`), step for
step, on the kernels of :mod:`.cloud_align` and :mod:`.cloud_kalman`:

1. the shape test (Kasa): is the yaw observable?
2. ICP from the prediction, on random subsets of the cluster (``icp_max_points``)
   and of the model (2 ×), drawn with the tracker's generator (:mod:`.cloud_random`);
3. if the centroid shift disagrees with it by more than ``realign`` (m: the config's
   ``realign_threshold`` voxels), a second ICP from the centroid shift (new subsets),
   kept if its two-sided chamfer cost on the last scan's points is under half the
   first's (the beam-lattice alias);
4. the position update of the CV filter (σ², or the centroid shift with the larger
   R = σ² + s² when ICP found too few pairs), then the yaw update, gated;
5. the model update and the re-anchoring of the reference point at its centroid.

One call per track instead of some forty numpy calls: the per-call overhead of
Python was as large as the arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

from . import cloud_align, cloud_kalman, cloud_random
from ._numba import jit

__all__ = [
    "measure",
    "predict_measure",
    "YAW_OBSERVABLE",
    "FALLBACK",
    "REALIGNED",
    "YAW_GATED",
    "SPEED_GATED",
]

# bits of measure's flags
YAW_OBSERVABLE, FALLBACK, REALIGNED, YAW_GATED, SPEED_GATED = 1, 2, 4, 8, 16


@jit
def _icp_on_subsets(rel, V, p, psi, with_yaw, init, st, iterations, max_points, voxel):
    """The reference's ``_icp`` draws: the cluster's subset first, then the model's
    (with replacement: which draws repeat a point goes to ICP, which searches once)."""
    dst = V
    dst_first = np.arange(V.shape[0])
    if V.shape[0] > max_points:
        ids = cloud_random.integers(st, V.shape[0], max_points)
        dst = V[ids]
        dst_first = cloud_align.first_draws(ids, V.shape[0])
    src_rel = rel
    src_first = np.arange(rel.shape[0])
    if rel.shape[0] > 2 * max_points:
        ids = cloud_random.integers(st, rel.shape[0], 2 * max_points)
        src_rel = rel[ids]
        src_first = cloud_align.first_draws(ids, rel.shape[0])
    src = cloud_align.rotate_points(src_rel, np.zeros(rel.shape[1]), psi, p)
    return cloud_align.icp_drawn(
        src, src_first, dst, dst_first, p, with_yaw, init, iterations, voxel
    )


@jit
def _rotate(psi, u):
    """R(ψ) u about z."""
    out = u.copy()
    c, s = math.cos(psi), math.sin(psi)
    out[0] = c * u[0] - s * u[1]
    out[1] = s * u[0] + c * u[1]
    return out


@jit
def measure(
    x, P, yx, yP, rel, rel_t, last_seen, co, extent, V, cV, st,
    yaw_rate, tol, sigma, sigma_yaw, gate_floor, voxel, iterations, max_points, gate1,
    realign, t, horizon,
):  # fmt: skip
    """Measure a track predicted to t (filters x, P and yaw yx, yP updated in place)
    by its cluster V (centroid cV). Returns (rel, rel_t, centroid offset, extent,
    flags) of the updated model; flags are the bits YAW_OBSERVABLE, FALLBACK (ICP
    failed: centroid measurement), REALIGNED (the second start won), YAW_GATED."""
    n = V.shape[1]
    flags = 0
    p_pred = x[:n].copy()
    psi_pred = yx[0]
    yaw_obs = yaw_rate and not cloud_align.is_round(rel, V, p_pred, psi_pred, tol)
    if yaw_obs:
        flags |= YAW_OBSERVABLE
    zero = np.zeros(n)
    dt_, dpsi, ok = _icp_on_subsets(
        rel, V, p_pred, psi_pred, yaw_obs, zero, st, iterations, max_points, voxel
    )
    pc = p_pred + _rotate(psi_pred, co)
    shift = cV - pc
    if ok and math.sqrt(np.sum((shift - dt_) ** 2)) > realign:
        dt2, dpsi2, ok2 = _icp_on_subsets(
            rel, V, p_pred, psi_pred, yaw_obs, shift, st, iterations, max_points, voxel
        )
        if ok2:
            k = 0
            for i in range(rel.shape[0]):
                if rel_t[i] == last_seen:
                    k += 1
            last_rel = np.empty((k, n))
            k = 0
            for i in range(rel.shape[0]):
                if rel_t[i] == last_seen:
                    for j in range(n):
                        last_rel[k, j] = rel[i, j]
                    k += 1
            last = cloud_align.rotate_points(last_rel, zero, psi_pred, p_pred)
            # clearly better only (f₂ < f₁ / 2): dropouts move a wall's centroid
            if cloud_align.second_start_wins(last, V, p_pred, dt_, dpsi, dt2, dpsi2, 2.0 * voxel):
                dt_, dpsi = dt2, dpsi2
                flags |= REALIGNED
    r = sigma * sigma
    if ok:
        z = p_pred + dt_
    else:
        flags |= FALLBACK
        z = p_pred + shift
        s = gate_floor + extent / 3.0
        r = sigma * sigma + s * s
    cloud_kalman.position_update(x, P, z, r)
    if yaw_obs and ok:
        # a yaw from points spread over a horizontal radius ρ is known to about σ/ρ;
        # an innovation beyond the gate is an ICP failure, not a turn
        acc = 0.0
        for i in range(V.shape[0]):
            acc += (V[i, 0] - cV[0]) ** 2 + (V[i, 1] - cV[1]) ** 2
        rho = math.sqrt(acc / V.shape[0])
        s_psi = max(sigma_yaw, sigma / max(rho, voxel))
        S = yP[0, 0] + s_psi * s_psi
        if dpsi * dpsi / S <= gate1:
            zy = np.empty(1)
            zy[0] = psi_pred + dpsi
            cloud_kalman.position_update(yx, yP, zy, s_psi * s_psi)
        else:
            flags |= YAW_GATED
    p = x[:n].copy()
    psi = yx[0]
    rel2, rel_t2, m, co2, ext2 = cloud_align.update_model(V, p, psi, rel, rel_t, t, voxel, horizon)
    d = _rotate(psi, m)  # p' = p + R m, v' = v + ω e_z × R m: the same motion
    for j in range(n):
        x[j] += d[j]
    if yaw_obs:
        x[n] -= yx[1] * d[1]
        x[n + 1] += yx[1] * d[0]
    return rel2, rel_t2, co2, ext2, flags


@jit
def predict_measure(
    x, P, yx, yP, rel, rel_t, last_seen, co, extent, V, cV, st,
    yaw_rate, tol, sigma, sigma_yaw, gate_floor, voxel, iterations, max_points, gate1,
    realign, t, horizon, dt, q, q_yaw, max_speed,
):  # fmt: skip
    """The track's two filters predicted by dt (if dt > 0) and :func:`measure`d, the
    filters put back as they were (before the prediction: a held track stays held) and
    SPEED_GATED set if the measured speed is not at most ``max_speed``. In the kernel,
    not in Python: saving and restoring the four arrays around every measurement, the
    prediction's call and the norm cost more per track in Python than they compute."""
    x0, P0, yx0, yP0 = x.copy(), P.copy(), yx.copy(), yP.copy()
    if dt > 0.0:
        cloud_kalman.track_predict(x, P, yx, yP, dt, q, q_yaw)
    rel2, rel_t2, co2, ext2, flags = measure(
        x, P, yx, yP, rel, rel_t, last_seen, co, extent, V, cV, st,
        yaw_rate, tol, sigma, sigma_yaw, gate_floor, voxel, iterations, max_points, gate1,
        realign, t, horizon,
    )  # fmt: skip
    n = V.shape[1]
    v2 = 0.0
    for j in range(n, 2 * n):
        v2 += x[j] * x[j]
    if not math.sqrt(v2) <= max_speed:
        x[:] = x0
        P[:] = P0
        yx[:] = yx0
        yP[:] = yP0
        flags |= SPEED_GATED
    return rel2, rel_t2, co2, ext2, flags
