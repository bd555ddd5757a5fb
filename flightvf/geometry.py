"""Obstacle geometry and rigid motion: shapes, surface samples and true distances.

The safe field (spec §2–§4) sees an obstacle only through sampled surface points
o_i(t) and their velocities ȯ_i(t). The safety figure of an experiment, however,
is the distance from the robot to the *true* geometry (the square, the cube),
which this module also provides, so the two can be compared.

A shape lives in its body frame (centred at the origin); an :class:`Obstacle`
places it in the world with a :class:`Motion`:

    o_i(t) = c(t) + R(t)·b_i,        ȯ_i(t) = ċ(t) + ω × (R(t)·b_i)

with c(t) the centre, R(t) a rotation about world z by yaw(t), ω = yaw_rate·ẑ.
In two dimensions the same formulas hold with R the planar rotation and
ω × r = yaw_rate·(−r_y, r_x).

Everything is vectorised numpy; nothing here does I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = [
    "Motion",
    "Shape",
    "Box",
    "Sphere",
    "Cylinder",
    "Polygon",
    "Wall",
    "Obstacle",
    "sample_obstacles",
    "sample_obstacles_many",
    "true_distance",
]


def _vec(value, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float).reshape(-1)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return a


# ---------------------------------------------------------------------------
# Motion
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Motion:
    """Rigid motion of an obstacle's body frame.

    center_j(t) = offset_j + velocity_j·t + amplitude_j·sin(omega_j·t + phase_j)
    yaw(t)      = yaw0 + yaw_rate·t   (about world z; the planar angle in 2-D)

    Vectors have the dimension n of the scenario (2 or 3). All-zero vectors
    (the defaults) adapt to whatever n the other vectors give; if every vector is
    zero, n is 3 unless ``dim`` says otherwise. :meth:`resized` adapts a motion to
    a shape's dimension.
    """

    offset: tuple = (0.0, 0.0, 0.0)
    velocity: tuple = (0.0, 0.0, 0.0)
    amplitude: tuple = (0.0, 0.0, 0.0)
    omega: tuple = (0.0, 0.0, 0.0)
    phase: tuple = (0.0, 0.0, 0.0)
    yaw0: float = 0.0
    yaw_rate: float = 0.0
    dim: int | None = None
    n: int = field(init=False)

    _FIELDS = ("offset", "velocity", "amplitude", "omega", "phase")

    def __post_init__(self) -> None:
        arrays = {k: _vec(getattr(self, k), k) for k in self._FIELDS}
        lengths = {len(a) for a in arrays.values() if np.any(a != 0.0)}
        if self.dim is not None:
            n = int(self.dim)
        elif len(lengths) == 1:
            n = lengths.pop()
        elif not lengths:
            n = 3
        else:
            raise ValueError(f"motion vectors have different lengths {sorted(lengths)}")
        if n not in (2, 3):
            raise ValueError(f"motion dimension must be 2 or 3, got {n}")
        for k, a in arrays.items():
            if len(a) != n:
                if np.any(a != 0.0):
                    raise ValueError(f"{k}: expected {n} components, got {len(a)}")
                a = np.zeros(n)
            a.setflags(write=False)
            object.__setattr__(self, k, a)
        for k in ("yaw0", "yaw_rate"):
            v = float(getattr(self, k))
            if not math.isfinite(v):
                raise ValueError(f"{k}: must be finite")
            object.__setattr__(self, k, v)
        object.__setattr__(self, "n", n)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Motion):
            return NotImplemented
        same = all(np.array_equal(getattr(self, k), getattr(other, k)) for k in self._FIELDS)
        return same and (self.yaw0, self.yaw_rate, self.n) == (other.yaw0, other.yaw_rate, other.n)

    __hash__ = None  # type: ignore[assignment]

    def resized(self, n: int) -> Motion:
        """The same motion in dimension n (dropping only zero components)."""
        if n == self.n:
            return self
        kw = {}
        for k in self._FIELDS:
            a = getattr(self, k)
            if len(a) > n:
                if np.any(a[n:] != 0.0):
                    raise ValueError(f"{k}: a {self.n}-D motion cannot be used in {n}-D")
                a = a[:n]
            else:
                a = np.concatenate([a, np.zeros(n - len(a))])
            kw[k] = a
        return Motion(**kw, yaw0=self.yaw0, yaw_rate=self.yaw_rate, dim=n)

    def center(self, t: float) -> np.ndarray:
        return (
            self.offset + self.velocity * t + self.amplitude * np.sin(self.omega * t + self.phase)
        )

    def center_velocity(self, t: float) -> np.ndarray:
        return self.velocity + self.amplitude * self.omega * np.cos(self.omega * t + self.phase)

    def yaw(self, t: float) -> float:
        return self.yaw0 + self.yaw_rate * t

    def rotation(self, t: float) -> np.ndarray:
        """R(t), body to world: rotation by yaw(t) about world z."""
        c, s = math.cos(self.yaw(t)), math.sin(self.yaw(t))
        if self.n == 2:
            return np.array([[c, -s], [s, c]])
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def quat_xyzw(self, t: float) -> np.ndarray:
        """Orientation as a unit quaternion (x, y, z, w): yaw(t) about world z."""
        half = 0.5 * self.yaw(t)
        return np.array([0.0, 0.0, math.sin(half), math.cos(half)])

    def angular_velocity(self, t: float) -> np.ndarray:
        """ω in the world frame (3-D vector; in 2-D the scalar rate as a 1-vector)."""
        if self.n == 2:
            return np.array([self.yaw_rate])
        return np.array([0.0, 0.0, self.yaw_rate])

    def point_velocities(self, t: float, r_world: np.ndarray) -> np.ndarray:
        """ċ(t) + ω × r for world-frame offsets r = R(t)·b from the centre."""
        v = r_world[:, [1, 0]] * np.array([-self.yaw_rate, self.yaw_rate])
        if self.n == 3:
            v = np.concatenate([v, np.zeros((len(r_world), 1))], axis=1)
        return v + self.center_velocity(t)


# ---------------------------------------------------------------------------
# Shapes (body frame, centred at the origin)
# ---------------------------------------------------------------------------


class Shape(Protocol):
    n: int

    def surface_points(self, spacing: float) -> np.ndarray: ...

    def distance(self, points_body: np.ndarray) -> np.ndarray: ...


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name}: must be > 0, got {value}")


def _check_spacing(spacing: float) -> float:
    spacing = float(spacing)
    _check_positive("spacing", spacing)
    return spacing


def _as_points(points: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
    p = np.asarray(points, dtype=float)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    if p.shape[1] != n:
        raise ValueError(f"points have dimension {p.shape[1]}, shape is {n}-D")
    return p, single


def _circle_points(radius: float, spacing: float) -> np.ndarray:
    m = max(8, math.ceil(2.0 * math.pi * radius / spacing))
    a = 2.0 * math.pi * np.arange(m) / m
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def _disk_points(radius: float, spacing: float) -> np.ndarray:
    """Concentric rings filling a disk (centre point first)."""
    rings = [np.zeros((1, 2))]
    k = math.ceil(radius / spacing)
    for r in np.linspace(0.0, radius, k + 1)[1:]:
        rings.append(_circle_points(r, spacing))
    return np.concatenate(rings)


@dataclass(frozen=True)
class Box:
    """Axis-aligned box (body frame) of full side lengths ``size``; a rectangle in 2-D."""

    size: tuple

    def __post_init__(self) -> None:
        size = _vec(self.size, "size")
        if len(size) not in (2, 3) or np.any(size <= 0.0):
            raise ValueError(f"size: 2 or 3 positive side lengths, got {self.size!r}")
        object.__setattr__(self, "size", tuple(size))

    @property
    def n(self) -> int:
        return len(self.size)

    @property
    def half(self) -> np.ndarray:
        return 0.5 * np.asarray(self.size)

    def surface_points(self, spacing: float) -> np.ndarray:
        """The lattice points of a grid of at most ``spacing`` that lie on the surface.

        Each axis j gets ceil(size_j / spacing) + 1 evenly spaced values, so corners
        and edges are sampled exactly and no point appears twice. Order: lexicographic.
        """
        spacing = _check_spacing(spacing)
        axes = [np.linspace(-h, h, math.ceil(2.0 * h / spacing) + 1) for h in self.half]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.n)
        on = np.zeros(len(grid), dtype=bool)
        for j, h in enumerate(self.half):
            on |= np.isclose(np.abs(grid[:, j]), h)
        return grid[on]

    def _distance_one(self, *q: float) -> float:
        out = inside = 0.0
        first = True
        for x, h in zip(q, self.size):
            d = abs(x) - 0.5 * h
            if d > 0.0:
                out += d * d
            inside = d if first else max(inside, d)
            first = False
        return math.sqrt(out) + min(inside, 0.0)

    def distance(self, points_body: np.ndarray) -> np.ndarray:
        """Signed distance to the box (exact; < 0 inside)."""
        p, single = _as_points(points_body, self.n)
        q = np.abs(p) - self.half
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        d = outside + inside
        return d[0] if single else d


@dataclass(frozen=True)
class Sphere:
    """Ball of ``radius`` centred at the body origin (a disk in 2-D, ``dim=2``)."""

    radius: float
    dim: int = 3

    def __post_init__(self) -> None:
        _check_positive("radius", self.radius)
        if self.dim not in (2, 3):
            raise ValueError(f"dim: 2 or 3, got {self.dim}")

    @property
    def n(self) -> int:
        return self.dim

    def surface_points(self, spacing: float) -> np.ndarray:
        """2-D: evenly spaced on the circle. 3-D: a Fibonacci lattice, ~spacing apart."""
        spacing = _check_spacing(spacing)
        if self.dim == 2:
            return _circle_points(self.radius, spacing)
        m = max(12, math.ceil(4.0 * math.pi * self.radius**2 / (0.866 * spacing**2)))
        i = np.arange(m) + 0.5
        z = 1.0 - 2.0 * i / m
        rho = np.sqrt(1.0 - z * z)
        a = math.pi * (3.0 - math.sqrt(5.0)) * i
        return self.radius * np.stack([rho * np.cos(a), rho * np.sin(a), z], axis=1)

    def _distance_one(self, *q: float) -> float:
        return math.sqrt(sum(x * x for x in q)) - self.radius

    def distance(self, points_body: np.ndarray) -> np.ndarray:
        p, single = _as_points(points_body, self.dim)
        d = np.linalg.norm(p, axis=1) - self.radius
        return d[0] if single else d


@dataclass(frozen=True)
class Cylinder:
    """Capped cylinder, axis along body z, centred at the origin.

    In 2-D (``dim=2``) it is its footprint, a disk of ``radius`` (a pole seen
    from above, as the 2-D scenarios are flown at a fixed altitude).
    """

    radius: float
    height: float
    dim: int = 3

    def __post_init__(self) -> None:
        _check_positive("radius", self.radius)
        _check_positive("height", self.height)
        if self.dim not in (2, 3):
            raise ValueError(f"dim: 2 or 3, got {self.dim}")

    @property
    def n(self) -> int:
        return self.dim

    def surface_points(self, spacing: float) -> np.ndarray:
        """Side rings (bottom to top) then the two caps as concentric rings."""
        spacing = _check_spacing(spacing)
        ring = _circle_points(self.radius, spacing)
        if self.dim == 2:
            return ring
        hz = 0.5 * self.height
        zs = np.linspace(-hz, hz, math.ceil(self.height / spacing) + 1)
        side = np.concatenate([np.column_stack([ring, np.full(len(ring), z)]) for z in zs])
        disk = _disk_points(self.radius, spacing)
        disk = disk[np.linalg.norm(disk, axis=1) < self.radius - 1e-9]  # rim is on the side
        caps = [np.column_stack([disk, np.full(len(disk), z)]) for z in (-hz, hz)]
        return np.concatenate([side, *caps])

    def distance(self, points_body: np.ndarray) -> np.ndarray:
        p, single = _as_points(points_body, self.dim)
        r = np.linalg.norm(p[:, :2], axis=1) - self.radius
        if self.dim == 2:
            return r[0] if single else r
        q = np.stack([r, np.abs(p[:, 2]) - 0.5 * self.height], axis=1)
        d = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        return d[0] if single else d


@dataclass(frozen=True, eq=False)
class Polygon:
    """Simple 2-D polygon (may be non-convex) given by its vertices in order."""

    vertices: tuple

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise ValueError("vertices: at least 3 points [x, y]")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices: must be finite")
        e = np.roll(v, -1, axis=0) - v
        if np.any(np.linalg.norm(e, axis=1) == 0.0):
            raise ValueError("vertices: repeated consecutive vertex")
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        if abs(area) < 1e-12:
            raise ValueError("vertices: polygon has zero area")
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)

    n = 2

    def _distance_one(self, x: float, y: float) -> float:
        # Plain floats: the runner asks for one point per step, where numpy's
        # per-call overhead would dominate a handful of edges.
        best = math.inf
        inside = False
        v = self.vertices.tolist()
        for (ax, ay), (bx, by) in zip(v, v[1:] + v[:1]):
            ex, ey = bx - ax, by - ay
            wx, wy = x - ax, y - ay
            u = min(1.0, max(0.0, (wx * ex + wy * ey) / (ex * ex + ey * ey)))
            best = min(best, (wx - u * ex) ** 2 + (wy - u * ey) ** 2)
            if (ay <= y) != (by <= y) and x < ax + (y - ay) * ex / ey:
                inside = not inside
        d = math.sqrt(best)
        return -d if inside else d

    def surface_points(self, spacing: float) -> np.ndarray:
        """Points along each edge, starting at its first vertex, at most ``spacing`` apart."""
        spacing = _check_spacing(spacing)
        v = self.vertices
        out = []
        for a, b in zip(v, np.roll(v, -1, axis=0)):
            m = math.ceil(np.linalg.norm(b - a) / spacing)
            u = np.arange(m)[:, None] / m
            out.append(a + u * (b - a))
        return np.concatenate(out)

    def distance(self, points_body: np.ndarray) -> np.ndarray:
        """Distance to the nearest edge, negative inside (even-odd rule)."""
        p, single = _as_points(points_body, 2)
        if single:
            return self._distance_one(float(p[0, 0]), float(p[0, 1]))
        a = self.vertices
        e = np.roll(a, -1, axis=0) - a  # (E, 2)
        wx = p[:, 0:1] - a[:, 0]  # (P, E)
        wy = p[:, 1:2] - a[:, 1]
        u = np.clip((wx * e[:, 0] + wy * e[:, 1]) / (e[:, 0] ** 2 + e[:, 1] ** 2), 0.0, 1.0)
        d = np.sqrt(np.min((wx - u * e[:, 0]) ** 2 + (wy - u * e[:, 1]) ** 2, axis=1))
        # Even-odd crossing test of a ray toward +x; horizontal edges never cross.
        ay, ey = a[:, 1], e[:, 1]
        py = p[:, 1:2]
        crosses = (ay <= py) != (ay + ey <= py)
        safe_ey = np.where(ey == 0.0, 1.0, ey)
        x_cross = a[:, 0] + (py - ay) * e[:, 0] / safe_ey
        inside = np.sum(crosses & (p[:, 0:1] < x_cross), axis=1) % 2 == 1
        d = np.where(inside, -d, d)
        return d[0] if single else d


@dataclass(frozen=True)
class Wall:
    """A wall: the half-space behind the plane (line in 2-D) through ``point`` with
    outward ``normal``. Sampled as a finite square patch of side ``extent``
    centred at ``point`` (the field only needs the part near the robot)."""

    point: tuple
    normal: tuple
    extent: float = 6.0

    def __post_init__(self) -> None:
        p, nrm = _vec(self.point, "point"), _vec(self.normal, "normal")
        if len(p) not in (2, 3) or len(nrm) != len(p):
            raise ValueError("point, normal: same dimension, 2 or 3")
        norm = np.linalg.norm(nrm)
        if norm == 0.0:
            raise ValueError("normal: must be non-zero")
        _check_positive("extent", self.extent)
        object.__setattr__(self, "point", tuple(p))
        object.__setattr__(self, "normal", tuple(nrm / norm))

    @property
    def n(self) -> int:
        return len(self.point)

    def _basis(self) -> np.ndarray:
        nrm = np.asarray(self.normal)
        if self.n == 2:
            return np.array([[-nrm[1], nrm[0]]])
        a = np.eye(3)[np.argmin(np.abs(nrm))]
        u = np.cross(nrm, a)
        u /= np.linalg.norm(u)
        return np.stack([u, np.cross(nrm, u)])

    def surface_points(self, spacing: float) -> np.ndarray:
        spacing = _check_spacing(spacing)
        k = np.linspace(-0.5 * self.extent, 0.5 * self.extent, math.ceil(self.extent / spacing) + 1)
        grid = np.stack(np.meshgrid(*([k] * (self.n - 1)), indexing="ij"), -1).reshape(
            -1, self.n - 1
        )
        return np.asarray(self.point) + grid @ self._basis()

    def distance(self, points_body: np.ndarray) -> np.ndarray:
        p, single = _as_points(points_body, self.n)
        d = (p - np.asarray(self.point)) @ np.asarray(self.normal)
        return d[0] if single else d


# ---------------------------------------------------------------------------
# Obstacle: shape + motion
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A shape moving rigidly with a :class:`Motion`, sampled every ``spacing`` metres.

    Point i of :meth:`sample` is always the same body point (stable ids).
    """

    id: str
    shape: Shape
    motion: Motion = field(default_factory=Motion)
    spacing: float = 0.05
    body_points: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.motion.resized(self.shape.n)
        object.__setattr__(self, "motion", m)
        body = np.ascontiguousarray(self.shape.surface_points(self.spacing), dtype=float)
        body.setflags(write=False)
        object.__setattr__(self, "body_points", body)
        static = m.yaw_rate == 0.0 and not np.any(m.velocity) and not np.any(m.amplitude * m.omega)
        object.__setattr__(self, "_static", None)
        if static:
            pts, vel = self._sample(0.0)
            pts.setflags(write=False)
            vel.setflags(write=False)
            object.__setattr__(self, "_static", (pts, vel))

    @property
    def n(self) -> int:
        return self.shape.n

    @property
    def is_static(self) -> bool:
        """True if the obstacle never moves (its samples are computed once)."""
        return self._static is not None

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """World points o_i(t) (N, n) and velocities ȯ_i(t) = ċ + ω × (R b_i) (N, n).

        The arrays of a static obstacle are shared and read-only.
        """
        if self._static is not None:
            return self._static
        return self._sample(t)

    def _sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        # Column arithmetic instead of a matrix product: this runs 2-4 times per
        # integration step, so it avoids building R and temporaries where it can.
        m, b = self.motion, self.body_points
        yaw = m.yaw0 + m.yaw_rate * t
        if yaw == 0.0:
            r = b
        else:
            c, s = math.cos(yaw), math.sin(yaw)
            r = b.copy()
            r[:, 0] = c * b[:, 0] - s * b[:, 1]
            r[:, 1] = s * b[:, 0] + c * b[:, 1]
        pts = r + m.center(t)
        vel = np.empty_like(b)
        vel[:] = m.center_velocity(t)
        if m.yaw_rate != 0.0:
            vel[:, 0] -= m.yaw_rate * r[:, 1]
            vel[:, 1] += m.yaw_rate * r[:, 0]
        return pts, vel

    def sample_many(
        self,
        ts: np.ndarray,
        compiled: bool = True,
        out: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``sample`` at several times at once: points and velocities (T, N, n).

        The same arithmetic as :meth:`sample`, broadcast over time, so that a
        fixed-step integrator takes a block of its stage times in one call. With
        ``compiled`` the per-point pass runs in :mod:`flightvf.motion_kernel` (one pass
        instead of a dozen numpy temporaries; equal bit for bit); without it, numpy.
        ``out``: (T, N, n) arrays to fill (then returned), else new arrays (a static
        obstacle returns read-only broadcast views).
        """
        ts = np.asarray(ts, dtype=float).reshape(-1)
        if self._static is not None:
            pts, vel = self._static
            shape = (len(ts), *pts.shape)
            if out is not None:
                out[0][:], out[1][:] = pts, vel
                return out
            return np.broadcast_to(pts, shape), np.broadcast_to(vel, shape)
        m, b = self.motion, self.body_points
        tc = ts[:, None]
        center = m.offset + m.velocity * tc + m.amplitude * np.sin(m.omega * tc + m.phase)
        center_velocity = m.velocity + m.amplitude * m.omega * np.cos(m.omega * tc + m.phase)
        yaw = m.yaw0 + m.yaw_rate * ts
        if compiled:
            from flightvf.motion_kernel import rigid_samples

            return rigid_samples(b, yaw, center, center_velocity, m.yaw_rate, out)
        r = np.broadcast_to(b, (len(ts), *b.shape)).copy()
        turned = yaw != 0.0
        if np.any(turned):
            c = np.cos(yaw[turned])[:, None]
            s = np.sin(yaw[turned])[:, None]
            r[turned, :, 0] = c * b[:, 0] - s * b[:, 1]
            r[turned, :, 1] = s * b[:, 0] + c * b[:, 1]
        pts = r + center[:, None, :]
        vel = np.empty_like(r)
        vel[:] = center_velocity[:, None, :]
        if m.yaw_rate != 0.0:
            vel[:, :, 0] -= m.yaw_rate * r[:, :, 1]
            vel[:, :, 1] += m.yaw_rate * r[:, :, 0]
        if out is not None:
            out[0][:], out[1][:] = pts, vel
            return out
        return pts, vel

    def to_body(self, p: np.ndarray, t: float) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        return (p - self.motion.center(t)) @ self.motion.rotation(t)

    def true_distance(self, p: np.ndarray, t: float) -> float | np.ndarray:
        """Signed distance from p (n,) or (P, n) to the true shape at time t (< 0 inside)."""
        p = np.asarray(p, dtype=float)
        one = getattr(self.shape, "_distance_one", None)
        if p.ndim == 1 and one is not None and p.shape[0] == self.n:
            # One point per integration step: plain floats beat numpy's call overhead.
            m = self.motion
            q = (p - m.center(t)).tolist()
            yaw = m.yaw0 + m.yaw_rate * t
            if yaw != 0.0:
                c, s = math.cos(yaw), math.sin(yaw)
                q[0], q[1] = c * q[0] + s * q[1], -s * q[0] + c * q[1]
            return one(*q)
        return self.shape.distance(self.to_body(p, t))

    def true_distance_along(self, P: np.ndarray, ts: np.ndarray) -> list[float]:
        """``true_distance(P[k], ts[k])`` for every k (a trajectory), the same floats: the
        centres of all times in one numpy pass instead of one pass a step."""
        P, ts = np.asarray(P, dtype=float), np.asarray(ts, dtype=float)
        one = getattr(self.shape, "_distance_one", None)
        if one is None or P.ndim != 2 or P.shape[1] != self.n or len(P) != len(ts):
            return [float(self.true_distance(p, t)) for p, t in zip(P, ts)]
        m = self.motion
        Q = (P - m.center(ts[:, None])).tolist()
        out = []
        for q, yaw in zip(Q, (m.yaw0 + m.yaw_rate * ts).tolist()):
            if yaw != 0.0:
                c, s = math.cos(yaw), math.sin(yaw)
                q[0], q[1] = c * q[0] + s * q[1], -s * q[0] + c * q[1]
            out.append(one(*q))
        return out


def true_distance_along(obstacles, P: np.ndarray, ts: np.ndarray) -> list[float]:
    """``true_distance(obstacles, P[k], ts[k])`` for every k, the same floats."""
    if not obstacles:
        return [math.inf] * len(ts)
    return [min(ds) for ds in zip(*(o.true_distance_along(P, ts) for o in obstacles))]


def sample_obstacles(obstacles, t: float) -> tuple[np.ndarray, np.ndarray]:
    """All obstacles' samples stacked (points, velocities), in obstacle order."""
    if not obstacles:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if len(obstacles) == 1:
        return obstacles[0].sample(t)
    pv = [o.sample(t) for o in obstacles]
    return np.concatenate([a for a, _ in pv]), np.concatenate([b for _, b in pv])


def sample_obstacles_many(obstacles, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sample_obstacles`` at several times: (T, N, n) points and velocities."""
    ts = np.asarray(ts, dtype=float).reshape(-1)
    if not obstacles:
        return np.zeros((len(ts), 0, 3)), np.zeros((len(ts), 0, 3))
    if len(obstacles) == 1:
        return obstacles[0].sample_many(ts)
    # Each obstacle fills its own slice: no per-obstacle arrays to concatenate.
    sizes = [len(o.body_points) for o in obstacles]
    n = obstacles[0].n
    pts, vel = np.empty((len(ts), sum(sizes), n)), np.empty((len(ts), sum(sizes), n))
    a = 0
    for o, size in zip(obstacles, sizes):
        o.sample_many(ts, out=(pts[:, a : a + size], vel[:, a : a + size]))
        a += size
    return pts, vel


def true_distance(obstacles, p: np.ndarray, t: float) -> float | np.ndarray:
    """Minimum signed true distance over obstacles (inf without obstacles)."""
    if not obstacles:
        p = np.asarray(p)
        return math.inf if p.ndim == 1 else np.full(len(p), np.inf)
    ds = [o.true_distance(p, t) for o in obstacles]
    return np.min(np.stack(ds), axis=0) if np.ndim(ds[0]) else min(ds)


def peak_surface_speed(obstacles, duration: float, samples: int = 81) -> float:
    """The largest surface-point speed ‖ȯ_i(t)‖ over t in [0, duration] (sampled), m/s."""
    ts = np.linspace(0.0, max(float(duration), 0.0), max(int(samples), 2))
    peak = 0.0
    for ob in obstacles:
        vel = ob.sample_many(ts)[1]
        if vel.size:
            peak = max(peak, float(np.sqrt((vel * vel).sum(axis=2)).max()))
    return peak
