"""What an obstacle sensor does not see: blind arcs and the obstacles they can hide.

The field's guarantee needs the obstacle points o_i(t) of every obstacle near enough
to matter (spec §2). A sensor that covers only part of the horizon (one forward
depth camera: 73°) never reports an obstacle that comes from its blind side, and no
margin helps against what is never seen: over MAVLink the forward camera's flights
touched the obstacle in three of four scenarios (docs/results/sensing.md).

Coverage is given as arcs of the horizontal plane in the body frame, in degrees
clockwise from the nose seen from above (the convention of MAVLink's
OBSTACLE_DISTANCE ``angle_offset``), e.g. ``((-43.5, 43.5),)`` for one forward
camera. A blind gap of angular width g hides an obstacle of horizontal half-width ρ
entirely only while the obstacle fits in it: from the vehicle, ρ subtends
2·asin(ρ/r), so the obstacle is unseen at every range r > ρ / sin(g/2) (the
*hiding distance*; a gap of 180° or more hides it down to r = ρ, i.e. until contact).
A gap is harmless only if every obstacle becomes visible before the inflated field
must act on it, i.e. if its hiding distance is at least the reach of the field,
r_in + δ(w) + 2·width(w) for the worst approach speed w (vehicle_model: where a
point starts to ask for its margin, plus the ramp). That is necessary, not
sufficient: the tracker also needs a few scans after the obstacle appears.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["FULL", "blind_gaps", "covered_degrees", "hiding_distance", "min_half_width"]

FULL: tuple[tuple[float, float], ...] = ((-180.0, 180.0),)


def _intervals(arcs: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    """The arcs as merged, sorted intervals of [0, 360)."""
    pieces: list[tuple[float, float]] = []
    for a, b in arcs:
        a, b = float(a), float(b)
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise ValueError(f"an arc must be finite [from, to] with from < to, got [{a}, {b}]")
        if b - a >= 360.0:
            return [(0.0, 360.0)]
        a0 = a % 360.0
        b0 = a0 + (b - a)
        if b0 <= 360.0:
            pieces.append((a0, b0))
        else:
            pieces += [(a0, 360.0), (0.0, b0 - 360.0)]
    pieces.sort()
    merged: list[tuple[float, float]] = []
    for a, b in pieces:
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def covered_degrees(arcs: Sequence[Sequence[float]]) -> float:
    """Degrees of the horizon the arcs cover together (overlaps counted once)."""
    return sum(b - a for a, b in _intervals(arcs))


def blind_gaps(arcs: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    """The blind gaps between the arcs as (start, width) in degrees, start in [0, 360)."""
    iv = _intervals(arcs)
    if not iv:
        return [(0.0, 360.0)]
    gaps = [(b, a2 - b) for (_, b), (a2, _) in zip(iv, iv[1:]) if a2 > b]
    wrap = iv[0][0] + 360.0 - iv[-1][1]
    if wrap > 0.0:
        gaps.append((iv[-1][1] % 360.0, wrap))
    return gaps


def hiding_distance(gap_deg: float, half_width: float) -> float:
    """The range beyond which an obstacle of half-width ρ fits unseen in a gap of g°:
    ρ / sin(min(g/2, 90°)) (m); the obstacle is seen only nearer than this."""
    half = math.radians(min(float(gap_deg), 180.0)) / 2.0
    return math.inf if half <= 0.0 else float(half_width) / math.sin(half)


def min_half_width(body_points: Sequence[np.ndarray], directions: int = 180) -> float:
    """Half the narrowest horizontal extent over the obstacles' surface points (m): the
    half-width ρ of the thinnest obstacle as a sensor in the horizontal plane sees it
    edge-on (each (N, n) array in its body frame; only x, y are used)."""
    ang = np.linspace(0.0, math.pi, int(directions), endpoint=False)
    u = np.column_stack([np.cos(ang), np.sin(ang)])
    best = math.inf
    for pts in body_points:
        xy = np.asarray(pts, dtype=float)[:, :2]
        if len(xy) == 0:
            continue
        proj = xy @ u.T
        best = min(best, float((proj.max(axis=0) - proj.min(axis=0)).min()) / 2.0)
    return best
