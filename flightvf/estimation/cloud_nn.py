"""Nearest neighbours in a point set: a uniform grid, exact, compiled.

The cloud tracker asks three kinds of nearest-neighbour questions of small point
sets (a few hundred to some ten thousand points, rebuilt every scan): ICP's
nearest model point of each measurement (exact, any distance), the two-sided
chamfer cost (distances truncated at τ) and the fragment test (is a cluster within
a gap of a track?). A k-d tree answers them, but building and querying one from
Python costs tens of microseconds per call, which is the tracker's budget for a
whole track. A uniform grid costs a counting sort to build and, for points near
the set, a look at the 3ⁿ cells around the query.

The grid (``build``) sorts the points by cell (CSR: ``start[c]:start[c + 1]`` are
the rows of cell c). A query (``nearest``) visits the cells in rings of growing
Chebyshev radius r around its own cell until it has a first candidate at distance
b (usually in its own cell), then scans every cell that meets the cube q ± b: the
nearest point is no farther than the candidate, so it lies in that cube. The
answer is the exact nearest point, as a k-d tree's (ties aside), not an
approximation. A good guess (ICP's partner of the last iteration) replaces the
rings, and is kept without any search while the query has moved less than the gap
between it and the bound on every other point (``nearest_all_hinted``). With
``rmax`` the rings stop once every unvisited cell is farther than rmax (after ring
r, at least r·h plus q's distance to its cell's faces). The chamfer cost's truncated
question (the distance only if below τ) skips the rings: ``nearest_within`` scans
the cells of the cube q ± τ once.

The cell edge h is the caller's, doubled until the dense cell array has at most
max(N, 64) cells, so memory stays O(N) for any extent (a 100 m wall). Points are
(N, 2) or (N, 3); a 2-D set is a 3-D one with a single layer of cells.
"""

from __future__ import annotations

import math

import numpy as np

from ._numba import jit

__all__ = [
    "build",
    "build_limit",
    "nearest",
    "nearest_all",
    "nearest_all_hinted",
    "nearest_within",
    "min_distance",
    "min_distance_grid",
]


@jit
def _coord(X, i, j):
    """X[i, j], or 0 for the missing z of a 2-D set."""
    return X[i, j] if j < X.shape[1] else 0.0


@jit
def build(X, h):
    """The grid of the rows of X (N, n) with cell edge ≥ h: (lo, h, dims, start, Xs, perm).

    ``Xs`` (N, 3) holds the points sorted by cell (z = 0 in 2-D) and ``perm`` their
    rows in X; ``start`` (cells + 1) the CSR offsets of each cell in ``Xs``."""
    return build_limit(X, h, max(X.shape[0], 64))


@jit
def build_limit(X, h, limit):
    """:func:`build` with at most ``limit`` cells (h doubled until the box fits): the
    grid of a set's distinct rows laid out as the grid of all its rows would be."""
    N = X.shape[0]
    lo = np.zeros(3)
    hi = np.zeros(3)
    for j in range(3):
        lo[j] = math.inf
        hi[j] = -math.inf
    for i in range(N):
        for j in range(3):
            x = _coord(X, i, j)
            lo[j] = min(lo[j], x)
            hi[j] = max(hi[j], x)
    if N == 0:
        lo[:] = 0.0
        hi[:] = 0.0
    dims = np.ones(3, dtype=np.int64)
    while True:
        total = 1.0
        for j in range(3):
            total *= math.floor((hi[j] - lo[j]) / h) + 1.0
        if total <= limit:
            break
        h *= 2.0  # a sparse extent: coarser cells, the same exact answers
    for j in range(3):
        dims[j] = np.int64(math.floor((hi[j] - lo[j]) / h)) + 1
    ncell = dims[0] * dims[1] * dims[2]
    cell = np.empty(N, dtype=np.int64)
    start = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(N):
        c = 0
        stride = 1
        for j in range(3):
            k = min(np.int64((_coord(X, i, j) - lo[j]) / h), dims[j] - 1)
            c += k * stride
            stride *= dims[j]
        cell[i] = c
        start[c + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    perm = np.empty(N, dtype=np.int64)
    Xs = np.empty((N, 3))
    for i in range(N):
        k = fill[cell[i]]
        fill[cell[i]] += 1
        perm[k] = i
        for j in range(3):
            Xs[k, j] = _coord(X, i, j)
    return lo, h, dims, start, Xs, perm


@jit
def nearest(grid, q0, q1, q2, rmax, hint):
    """(squared distance, row in X, position in the grid, lower bound) of the point
    nearest to q; (inf, −1, −1, 0) if none is closer than ``rmax`` (inf: the exact
    nearest of a non-empty set). ``hint`` (a position in the grid, or −1) is a likely
    answer, such as the previous ICP iteration's: it stands in for the ring search's
    candidate. The lower bound is on the distance from q to every *other* point: the
    second nearest of the points looked at, or the distance to the cells not looked at."""
    lo, h, dims, start, Xs, perm = grid
    if Xs.shape[0] == 0:
        return math.inf, -1, -1, 0.0
    # far queries: clamp before the cast (the ring bounds below only need the side)
    qx = np.int64(max(min(math.floor((q0 - lo[0]) / h), 1e15), -1e15))
    qy = np.int64(max(min(math.floor((q1 - lo[1]) / h), 1e15), -1e15))
    qz = np.int64(max(min(math.floor((q2 - lo[2]) / h), 1e15), -1e15))
    nx, ny, nz = dims[0], dims[1], dims[2]
    # rings before r0 hold no cell; after rlast every cell has been visited
    r0 = max(max(-qx, qx - (nx - 1)), max(max(-qy, qy - (ny - 1)), max(-qz, qz - (nz - 1))))
    r0 = max(r0, 0)
    rlast = max(max(qx, nx - 1 - qx), max(max(qy, ny - 1 - qy), max(qz, nz - 1 - qz)))
    # q's offsets from the low faces of its own cell: the distance from q to a cell
    # k cells below is f + (k − 1) h, k cells above (h − f) + (k − 1) h
    fx = q0 - (lo[0] + qx * h)
    fy = q1 - (lo[1] + qy * h)
    fz = q2 - (lo[2] + qz * h)
    # Distance from q to the nearest face of its own cell that has a neighbour cell
    # beyond it: after ring r every unvisited point is at least r·h + m0 away.
    m0 = math.inf
    if 0 < qx < nx:
        m0 = min(m0, max(fx, 0.0))
    if -1 <= qx < nx - 1:
        m0 = min(m0, max(h - fx, 0.0))
    if 0 < qy < ny:
        m0 = min(m0, max(fy, 0.0))
    if -1 <= qy < ny - 1:
        m0 = min(m0, max(h - fy, 0.0))
    if 0 < qz < nz:
        m0 = min(m0, max(fz, 0.0))
    if -1 <= qz < nz - 1:
        m0 = min(m0, max(h - fz, 0.0))
    if m0 == math.inf or r0 > 0:
        m0 = 0.0
    best = math.inf if rmax == math.inf else rmax * rmax
    besti = -1
    second = math.inf  # squared distance of the second nearest point looked at
    if hint >= 0 and rmax == math.inf:
        e0, e1, e2 = Xs[hint, 0] - q0, Xs[hint, 1] - q1, Xs[hint, 2] - q2
        best = e0 * e0 + e1 * e1 + e2 * e2
        besti = hint
    else:
        # Rings of growing radius until a first candidate (usually in q's own cell).
        r = r0
        while r <= rlast:
            x0, x1 = max(qx - r, 0), min(qx + r, nx - 1)
            y0, y1 = max(qy - r, 0), min(qy + r, ny - 1)
            for cx in range(x0, x1 + 1):
                ax = abs(cx - qx) == r
                for cy in range(y0, y1 + 1):
                    if ax or abs(cy - qy) == r:  # on the ring's x-y border: every z
                        cz, zb, zs = max(qz - r, 0), min(qz + r, nz - 1), 1
                    else:  # inside it: only the ring's two z faces
                        cz, zb, zs = qz - r, qz + r, max(2 * r, 1)
                    while cz <= zb:
                        if 0 <= cz < nz:
                            c = cx + nx * (cy + ny * cz)
                            for k in range(start[c], start[c + 1]):
                                e0 = Xs[k, 0] - q0
                                e1 = Xs[k, 1] - q1
                                e2 = Xs[k, 2] - q2
                                d = e0 * e0 + e1 * e1 + e2 * e2
                                if d < best:
                                    second = best
                                    best = d
                                    besti = k
                                elif best < d < second:  # (duplicates of best: no bound)
                                    second = d
                        cz += zs
            if besti >= 0:
                break
            if r * h + m0 >= rmax:  # every unvisited point is at least this far
                break
            r += 1
        if besti < 0:
            return math.inf, -1, -1, 0.0
    # The candidate's distance b bounds the answer: it lies in the cube q ± b, whose
    # cells are few when the candidate is close. Scanning them all is exact.
    b = math.sqrt(best)
    if rmax == math.inf:
        # exact queries look a little wider than needed: a real second-nearest and a
        # margin of at least h/2 make the bound that lets the next ICP iteration keep
        # the partner without a search
        b = max(b, 0.5 * h)
    xa = max(np.int64(max(math.floor((q0 - b - lo[0]) / h), -1.0)), 0)
    xb = min(np.int64(min(math.floor((q0 + b - lo[0]) / h), nx + 0.0)), nx - 1)
    ya = max(np.int64(max(math.floor((q1 - b - lo[1]) / h), -1.0)), 0)
    yb = min(np.int64(min(math.floor((q1 + b - lo[1]) / h), ny + 0.0)), ny - 1)
    za = max(np.int64(max(math.floor((q2 - b - lo[2]) / h), -1.0)), 0)
    zb = min(np.int64(min(math.floor((q2 + b - lo[2]) / h), nz + 0.0)), nz - 1)
    for cz in range(za, zb + 1):
        for cy in range(ya, yb + 1):
            base = nx * (cy + ny * cz)  # the cells xa..xb of a row are contiguous
            for k in range(start[base + xa], start[base + xb + 1]):
                e0 = Xs[k, 0] - q0
                e1 = Xs[k, 1] - q1
                e2 = Xs[k, 2] - q2
                d = e0 * e0 + e1 * e1 + e2 * e2
                if d < best:
                    second = best
                    best = d
                    besti = k
                elif best < d < second:  # the best itself and its duplicates: no bound
                    second = d
    # every point not looked at lies outside the block of cells scanned: at least the
    # distance from q to the block's faces that have cells beyond them
    margin = math.inf
    if xa > 0:
        margin = min(margin, q0 - (lo[0] + xa * h))
    if xb < nx - 1:
        margin = min(margin, lo[0] + (xb + 1) * h - q0)
    if ya > 0:
        margin = min(margin, q1 - (lo[1] + ya * h))
    if yb < ny - 1:
        margin = min(margin, lo[1] + (yb + 1) * h - q1)
    if za > 0:
        margin = min(margin, q2 - (lo[2] + za * h))
    if zb < nz - 1:
        margin = min(margin, lo[2] + (zb + 1) * h - q2)
    lb = max(min(math.sqrt(second), margin), 0.0)
    return best, perm[besti], besti, lb


@jit
def nearest_within(grid, q0, q1, q2, rmax):
    """Squared distance from q to the nearest grid point closer than ``rmax`` (finite),
    inf if there is none: a truncated query, as the chamfer cost asks it.

    Every such point lies in the cube q ± rmax, so the cells that meet the cube are
    scanned once, with no ring search first (:func:`nearest` with rmax finds a first
    candidate in rings, then scans the cube q ± its distance, which visits the ring's
    cells again). The cube is widened by a relative 1e-9 so that rounding in the cell
    bounds cannot leave out a point just inside rmax; the test is d² < rmax², as in
    :func:`nearest`."""
    lo, h, dims, start, Xs, perm = grid
    best = rmax * rmax
    r = rmax * (1.0 + 1e-9)
    nx, ny, nz = dims[0], dims[1], dims[2]
    fxa, fxb = math.floor((q0 - r - lo[0]) / h), math.floor((q0 + r - lo[0]) / h)
    fya, fyb = math.floor((q1 - r - lo[1]) / h), math.floor((q1 + r - lo[1]) / h)
    fza, fzb = math.floor((q2 - r - lo[2]) / h), math.floor((q2 + r - lo[2]) / h)
    # a cube that misses the grid's cells (points beyond the last face sit in the last cell)
    if fxb < 0 or fyb < 0 or fzb < 0 or fxa > nx - 1 or fya > ny - 1 or fza > nz - 1:
        return math.inf
    xa, xb = np.int64(max(fxa, 0.0)), np.int64(min(fxb, nx - 1.0))
    ya, yb = np.int64(max(fya, 0.0)), np.int64(min(fyb, ny - 1.0))
    za, zb = np.int64(max(fza, 0.0)), np.int64(min(fzb, nz - 1.0))
    for cz in range(za, zb + 1):
        for cy in range(ya, yb + 1):
            base = nx * (cy + ny * cz)  # the cells xa..xb of a row are contiguous
            for k in range(start[base + xa], start[base + xb + 1]):
                e0 = Xs[k, 0] - q0
                e1 = Xs[k, 1] - q1
                e2 = Xs[k, 2] - q2
                d = e0 * e0 + e1 * e1 + e2 * e2
                if d < best:
                    best = d
    return best if best < rmax * rmax else math.inf


@jit
def nearest_all(grid, Q, rmax):
    """Distances (not squared) and rows of the nearest grid point for each row of Q
    (inf and −1 beyond ``rmax``)."""
    M = Q.shape[0]
    dist = np.empty(M)
    idx = np.empty(M, dtype=np.int64)
    for i in range(M):
        d2, k, _, _ = nearest(grid, _coord(Q, i, 0), _coord(Q, i, 1), _coord(Q, i, 2), rmax, -1)
        dist[i] = math.sqrt(d2)
        idx[i] = k
    return dist, idx


@jit
def nearest_all_hinted(grid, Q, dist, idx, hints, lb, Qprev):
    """:func:`nearest_all` (exact, no rmax) into ``dist``, ``idx`` for a query set that
    moves a little between calls (ICP's iterations). ``hints`` (grid positions, −1 for
    none), ``lb`` (lower bounds on the distance to every other point) and ``Qprev``
    (the queries of the last call) carry over, updated in place.

    A query that moved by δ keeps its partner without a search when its distance to
    it is below lb − δ: every other point was at least lb from the old query, so at
    least lb − δ from the new one (triangle inequality; 1e-12 m kept for rounding).
    Otherwise the search starts from the hint."""
    n = Q.shape[1]
    lo, h, dims, start, Xs, perm = grid
    for i in range(Q.shape[0]):
        k = hints[i]
        if k >= 0:
            mv = 0.0
            d2 = 0.0
            for j in range(n):
                e = Q[i, j] - Qprev[i, j]
                mv += e * e
                f = Xs[k, j] - Q[i, j]
                d2 += f * f
            for j in range(n, 3):  # a 2-D set: the grid's z is 0
                d2 += Xs[k, j] * Xs[k, j]
            mv = math.sqrt(mv)
            d = math.sqrt(d2)
            if d < lb[i] - mv - 1e-12:
                dist[i] = d
                idx[i] = perm[k]
                lb[i] -= mv
                for j in range(n):
                    Qprev[i, j] = Q[i, j]
                continue
        d2, r, pos, low = nearest(
            grid, _coord(Q, i, 0), _coord(Q, i, 1), _coord(Q, i, 2), math.inf, k
        )
        dist[i] = math.sqrt(d2)
        idx[i] = r
        hints[i] = pos
        lb[i] = low
        for j in range(n):
            Qprev[i, j] = Q[i, j]


@jit
def min_distance(A, B, rmax):
    """min over rows a of A, b of B of |a − b|, if below ``rmax`` (else inf)."""
    return min_distance_grid(A, build(B, rmax), rmax)


@jit
def min_distance_grid(A, grid, rmax):
    """:func:`min_distance` to the points of ``grid`` (of any cell edge)."""
    if A.shape[0] == 0 or grid[4].shape[0] == 0:
        return math.inf
    best = rmax
    found = False
    for i in range(A.shape[0]):
        d2, k, _, _ = nearest(grid, _coord(A, i, 0), _coord(A, i, 1), _coord(A, i, 2), best, -1)
        if k >= 0:
            d = math.sqrt(d2)
            if d < best:
                best = d
                found = True
    return best if found else math.inf
