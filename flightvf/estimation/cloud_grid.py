"""Voxels and connected cells of a scan, compiled: steps 2 and 3 of :mod:`.cloud`.

The numpy reference (:mod:`.cloud_reference`) finds the occupied cells with
``np.unique`` (a sort of every return) and the clusters with a sparse adjacency
matrix and ``scipy.sparse.csgraph.connected_components``. Here a hash table of the
cells (open addressing, one pass over the returns) finds the unique cells, only
those are sorted (a radix sort, :func:`argsort_int`), and a union-find over the
3ⁿ − 1 neighbours joins them. The
results are the reference's, element for element:

* the voxels come in the order of their flat key (as ``np.unique`` gives them),
  each the mean of its returns summed in input order (as ``np.bincount``);
* cluster labels are numbered in the order of each cluster's first cell (as
  ``connected_components``, which labels from node 0 onwards), and the voxels of a
  cluster keep their order (a stable sort by label).

So the points the tracker sees, and the random subsets its ICP draws from them,
are the reference's. Cells are keyed as the reference keys them
(``_flat_keys``: one int64 per cell, the offsets from the minimum cell times the
spans' cumulative products).
"""

from __future__ import annotations

import math

import numpy as np

from ._numba import jit

__all__ = [
    "valid_rows",
    "voxel_means",
    "cell_labels",
    "segment",
    "neighbour_offsets",
    "argsort_int",
]

_EMPTY = -1


def neighbour_offsets(n: int) -> np.ndarray:
    """Half of the 3ⁿ − 1 neighbour offsets (the other half is their negatives), (k, n)."""
    g = np.array(np.meshgrid(*([(-1, 0, 1)] * n), indexing="ij")).reshape(n, -1).T
    keep = [tuple(o) > (0,) * n for o in g]
    return np.ascontiguousarray(g[np.array(keep)], dtype=np.int64)


@jit
def valid_rows(P, max_abs):
    """(finite (K,), inside (K,)): rows with every coordinate finite, and finite rows
    with every |coordinate| ≤ max_abs: step 1's two refusals in one pass."""
    K, n = P.shape
    finite = np.ones(K, dtype=np.bool_)
    inside = np.ones(K, dtype=np.bool_)
    for i in range(K):
        for j in range(n):
            x = P[i, j]
            if not math.isfinite(x):
                finite[i] = False
            elif abs(x) > max_abs:
                inside[i] = False
        if not finite[i]:
            inside[i] = True  # refused as non-finite, not counted again
    return finite, inside


@jit
def _mix(key):
    """splitmix64's finaliser: neighbouring cells land in unrelated slots (flat keys
    of a wall differ by multiples of a span, which a plain mask would collide)."""
    z = np.uint64(key)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.int64(z >> np.uint64(1))


@jit
def _table(n):
    size = 16
    while size < 2 * n:
        size *= 2
    return np.full(size, _EMPTY, dtype=np.int64), np.empty(size, dtype=np.int64)


@jit
def _find_or_add(keys, vals, key, new):
    """Slot of ``key`` (inserted with value ``new`` if absent); returns (value, added)."""
    mask = keys.shape[0] - 1
    s = _mix(key) & mask
    while True:
        k = keys[s]
        if k == key:
            return vals[s], False
        if k == _EMPTY:
            keys[s] = key
            vals[s] = new
            return new, True
        s = (s + 1) & mask


@jit
def _lookup(keys, vals, key):
    mask = keys.shape[0] - 1
    s = _mix(key) & mask
    while True:
        k = keys[s]
        if k == key:
            return vals[s]
        if k == _EMPTY:
            return -1
        s = (s + 1) & mask


@jit
def _cells(P, size, pad):
    """Integer cells floor(P / size) − their minimum (+ ``pad``), and the spans' strides."""
    K, n = P.shape
    c = np.empty((K, n), dtype=np.int64)
    for i in range(K):
        for j in range(n):
            c[i, j] = np.int64(math.floor(P[i, j] / size))
    mult = np.ones(n, dtype=np.int64)
    lo = np.zeros(n, dtype=np.int64)
    span = np.zeros(n, dtype=np.int64)
    for j in range(n):
        lo[j] = c[:, j].min() if K else 0
        span[j] = (c[:, j].max() - lo[j] if K else 0) + 1 + 2 * pad
    for j in range(1, n):
        mult[j] = mult[j - 1] * span[j - 1]
    key = np.empty(K, dtype=np.int64)
    for i in range(K):
        s = 0
        for j in range(n):
            c[i, j] = c[i, j] - lo[j] + pad
            s += c[i, j] * mult[j]
        key[i] = s
    return key, mult


@jit
def argsort_int(key):
    """``np.argsort(key, kind="stable")`` for int64 keys, by an LSD radix sort.

    The keys are taken as unsigned offsets u = key − min (exact in wrapping uint64
    arithmetic, whatever the range) and sorted digit by digit from the lowest, 8 or 11
    bits a pass; each pass is a counting sort, which keeps the order of equal digits,
    so after the pass on the highest non-zero digit the order is by u and, among equal
    keys, by position: the stable argsort. A pass costs O(K + 2^bits); voxel keys
    span about 2²¹ cells (two or three passes), where numba's comparison sort of
    random keys took ~40–80 ns per key."""
    K = key.shape[0]
    order = np.arange(K)
    if K < 2:
        return order
    lo = key.min()
    span = np.uint64(key.max()) - np.uint64(lo)
    bits = np.uint64(8) if K <= 1024 else np.uint64(11)
    nb = np.int64(1) << np.int64(bits)
    mask = np.uint64(nb - 1)
    u = np.empty(K, dtype=np.uint64)
    for i in range(K):
        u[i] = np.uint64(key[i]) - np.uint64(lo)
    tmp = np.empty(K, dtype=np.int64)
    cnt = np.empty(nb + 1, dtype=np.int64)
    shift = np.uint64(0)
    while True:
        cnt[:] = 0
        for i in range(K):  # the histogram does not depend on the order
            cnt[np.int64((u[i] >> shift) & mask) + 1] += 1
        for b in range(nb):
            cnt[b + 1] += cnt[b]
        for i in range(K):
            o = order[i]
            b = np.int64((u[o] >> shift) & mask)
            tmp[cnt[b]] = o
            cnt[b] += 1
        order, tmp = tmp, order
        shift += bits
        if shift >= np.uint64(64) or (span >> shift) == np.uint64(0):
            return order


@jit
def _unique(key):
    """Sorted unique keys and the index of each input's key in them (np.unique's pair)."""
    K = key.shape[0]
    tk, tv = _table(K)
    first = np.empty(K, dtype=np.int64)  # id (first appearance) of each row
    ukey = np.empty(K, dtype=np.int64)
    m = 0
    for i in range(K):
        v, added = _find_or_add(tk, tv, key[i], m)
        if added:
            ukey[m] = key[i]
            m += 1
        first[i] = v
    ukey = ukey[:m]
    order = argsort_int(ukey)
    rank = np.empty(m, dtype=np.int64)
    for r in range(m):
        rank[order[r]] = r
    inv = np.empty(K, dtype=np.int64)
    for i in range(K):
        inv[i] = rank[first[i]]
    return ukey[order], inv


@jit
def voxel_means(P, voxel):
    """The mean point of each occupied voxel (V, n), in flat-key order, and the voxel
    of each row of P (K,)."""
    K, n = P.shape
    key, _ = _cells(P, voxel, 0)
    ukey, inv = _unique(key)
    m = ukey.shape[0]
    V = np.zeros((m, n))
    cnt = np.zeros(m)
    for i in range(K):
        r = inv[i]
        cnt[r] += 1.0
        for j in range(n):
            V[r, j] += P[i, j]
    for r in range(m):
        for j in range(n):
            V[r, j] /= cnt[r]
    return V, inv


@jit
def _root(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@jit
def cell_labels(P, size, offsets):
    """Connected components of the grid cells of edge ``size`` occupied by P (K, n),
    cells touching by a face, edge or corner joined: (label of each row, count)."""
    K, n = P.shape
    if K == 0:
        return np.zeros(0, dtype=np.int64), 0
    key, mult = _cells(P, size, 1)  # +1: neighbours of the border stay non-negative
    ukey, inv = _unique(key)
    C = ukey.shape[0]
    tk, tv = _table(C)
    for r in range(C):
        _find_or_add(tk, tv, ukey[r], r)
    parent = np.arange(C)
    for o in range(offsets.shape[0]):
        delta = 0
        for j in range(n):
            delta += offsets[o, j] * mult[j]
        for r in range(C):
            s = _lookup(tk, tv, ukey[r] + delta)
            if s >= 0:
                a, b = _root(parent, r), _root(parent, s)
                if a != b:
                    if a < b:
                        parent[b] = a
                    else:
                        parent[a] = b
    lab_cell = np.full(C, -1, dtype=np.int64)
    m = 0
    for r in range(C):  # labels in the order of each component's first cell
        a = _root(parent, r)
        if lab_cell[a] < 0:
            lab_cell[a] = m
            m += 1
        lab_cell[r] = lab_cell[a]
    lab = np.empty(K, dtype=np.int64)
    for i in range(K):
        lab[i] = lab_cell[inv[i]]
    return lab, m


@jit
def segment(P, voxel, cluster_distance, offsets):
    """Voxel means of P grouped by cluster: (V sorted by cluster (stable), bounds
    (m + 1), returns per cluster (m,), centroid (m, n), extent (m,): the largest
    distance of a voxel from its cluster's centroid)."""
    K, n = P.shape
    V, vox = voxel_means(P, voxel)
    nv = V.shape[0]
    lab, m = cell_labels(V, cluster_distance, offsets)
    raw = np.zeros(m, dtype=np.int64)
    for i in range(K):
        raw[lab[vox[i]]] += 1
    bounds = np.zeros(m + 1, dtype=np.int64)
    for v in range(nv):
        bounds[lab[v] + 1] += 1
    for k in range(m):
        bounds[k + 1] += bounds[k]
    fill = bounds[:-1].copy()
    Vs = np.empty((nv, n))
    for v in range(nv):  # counting sort: stable
        k = fill[lab[v]]
        fill[lab[v]] += 1
        for j in range(n):
            Vs[k, j] = V[v, j]
    cent = np.zeros((m, n))
    ext = np.zeros(m)
    for k in range(m):
        b0, b1 = bounds[k], bounds[k + 1]
        for v in range(b0, b1):
            for j in range(n):
                cent[k, j] += Vs[v, j]
        for j in range(n):
            cent[k, j] /= b1 - b0
        e = 0.0
        for v in range(b0, b1):
            d = 0.0
            for j in range(n):
                d += (Vs[v, j] - cent[k, j]) ** 2
            e = max(e, d)
        ext[k] = math.sqrt(e)
    return Vs, bounds, raw, cent, ext


@jit
def segment_kept(P, voxel, cluster_distance, offsets, min_points):
    """:func:`segment` keeping the clusters of at least ``min_points`` returns: (V, their
    rows lo:hi in V, centroids, extents, the returns of the others (clutter)). The
    filter in the kernel: its handful of numpy calls cost ~40 µs a scan in Python."""
    V, bounds, raw, cent, ext = segment(P, voxel, cluster_distance, offsets)
    m, n = cent.shape
    kept = 0
    clutter = 0
    for k in range(m):
        if raw[k] >= min_points:
            kept += 1
        else:
            clutter += raw[k]
    lo = np.empty(kept, dtype=np.int64)
    hi = np.empty(kept, dtype=np.int64)
    cent_k = np.empty((kept, n))
    ext_k = np.empty(kept)
    i = 0
    for k in range(m):
        if raw[k] >= min_points:
            lo[i], hi[i] = bounds[k], bounds[k + 1]
            for j in range(n):
                cent_k[i, j] = cent[k, j]
            ext_k[i] = ext[k]
            i += 1
    return V, lo, hi, cent_k, ext_k, clutter
