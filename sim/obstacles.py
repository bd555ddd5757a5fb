"""PyBullet bodies for the obstacles of a scenario, moved along their scripted motion.

Each :class:`flightvf.geometry.Obstacle` becomes one static (mass 0) body whose
pose is reset every step to ``motion.center(t)`` and ``motion.yaw(t)``, so the
simulator and the kinematic runner see the same trajectory. Boxes, spheres and
cylinders map to Bullet primitives; walls to a thick slab behind their plane;
2-D polygons to a convex hull (or, if non-convex, a compound of triangular
prisms). A 2-D scenario is flown at ``scenario.altitude``: its shapes become
vertical prisms from the ground to twice that altitude, centred on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from flightvf import geometry as geo

__all__ = ["ObstacleSet", "ObstacleBody", "WALL_THICKNESS", "WALL_EXTENT"]

WALL_THICKNESS = 1.0  # m of slab behind a wall's plane
WALL_EXTENT = 60.0  # m, side of the slab (the geometric wall is a half-space)
_COLORS = [(0.9, 0.4, 0.1, 0.8), (0.2, 0.6, 0.9, 0.8), (0.3, 0.8, 0.3, 0.8), (0.8, 0.3, 0.7, 0.8)]


def _quat_z_to(n) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) rotating +z onto the unit vector n."""
    nx, ny, nz = n
    if nz < -0.999999:
        return (1.0, 0.0, 0.0, 0.0)
    # axis z × n, half-angle formula
    x, y, z, w = -ny, nx, 0.0, 1.0 + nz
    s = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / s, y / s, z / s, w / s)


def _quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


_IDENTITY = (0.0, 0.0, 0.0, 1.0)


def _yaw_only(q: tuple) -> tuple:
    """``_quat_mul(q, _IDENTITY)`` for a yaw quaternion (0, 0, s, c), the same floats
    (0.0 + s turns a -0.0 into 0.0 as the product does) without the 16 products."""
    return (0.0, 0.0, 0.0 + q[2], q[3])


def _is_convex(v: np.ndarray) -> bool:
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def _ear_clip(v: np.ndarray) -> list[tuple[int, int, int]]:
    """Triangles of a simple polygon (ear clipping, O(n^3) worst case; polygons are small)."""
    idx = list(range(len(v)))
    area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    sign = 1.0 if area > 0 else -1.0
    tris = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    while len(idx) > 3:
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = v[i0], v[i1], v[i2]
            if sign * cross(a, b, c) <= 1e-12:
                continue
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                q = v[j]
                if (
                    sign * cross(a, b, q) >= 0
                    and sign * cross(b, c, q) >= 0
                    and sign * cross(c, a, q) >= 0
                ):
                    inside = True
                    break
            if not inside:
                tris.append((i0, i1, i2))
                idx.pop(k)
                break
        else:  # numerically degenerate: fan the rest
            tris += [(idx[0], idx[j], idx[j + 1]) for j in range(1, len(idx) - 1)]
            return tris
    tris.append(tuple(idx))
    return tris


@dataclass
class ObstacleBody:
    """One obstacle and its PyBullet body; ``index`` is its order in the scenario."""

    index: int
    obstacle: geo.Obstacle
    body: int
    z_lift: float | None  # altitude of a 2-D obstacle's plane (None in 3-D)
    base_quat: tuple  # fixed body-frame rotation of the Bullet shape (walls)
    base_offset: tuple  # Bullet body origin relative to the obstacle frame origin
    moving: bool

    def __post_init__(self) -> None:
        # The motion's coefficients as floats: the pose is evaluated every step.
        m = self.obstacle.motion
        n = m.n
        self._coef = [
            tuple(float(a[j]) for a in (m.offset, m.velocity, m.amplitude, m.omega, m.phase))
            for j in range(n)
        ]
        self._yaw = (float(m.yaw0), float(m.yaw_rate))
        self._seen_t: float | None = None
        self.placed: tuple = ()  # (origin, sin, cos of half the yaw) as last placed in Bullet
        self._seen: tuple = ()

    def observed(self, t: float) -> tuple:
        """(position (3,), yaw, velocity (3,), angular velocity (3,)) at t, what a motion-capture
        sample reports before noise; the arrays are read-only. Kept for the last t: every
        vehicle's sensors sample the same obstacles at the same steps."""
        if t != self._seen_t:
            pos, _ = self.pose(t)
            pos = np.asarray(pos)
            vel, omega = self.velocity(t)
            for a in (pos, vel, omega):
                a.setflags(write=False)
            self._seen = (pos, self.obstacle.motion.yaw(t), vel, omega)
            self._seen_t = t
        return self._seen

    def pose(self, t: float) -> tuple[tuple, tuple]:
        """World position and quaternion (x, y, z, w) of the obstacle frame at t."""
        sin = math.sin
        c = [o + v * t + (a * sin(w * t + ph) if a else 0.0) for o, v, a, w, ph in self._coef]
        pos = (c[0], c[1], c[2] if self.z_lift is None else self.z_lift)
        half = 0.5 * (self._yaw[0] + self._yaw[1] * t)
        return pos, (0.0, 0.0, sin(half), math.cos(half))

    def velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """World linear velocity of the frame origin and angular velocity, both (3,)."""
        v = self.obstacle.motion.center_velocity(t)
        v3 = np.zeros(3)
        v3[: len(v)] = v
        return v3, np.array([0.0, 0.0, self.obstacle.motion.yaw_rate])


def _is_moving(o: geo.Obstacle) -> bool:
    m = o.motion
    return bool(np.any(m.velocity != 0.0) or np.any(m.amplitude * m.omega != 0.0) or m.yaw_rate)


class ObstacleSet:
    """All obstacle bodies of a scenario (empty without one)."""

    def __init__(self, scenario, client: int) -> None:
        self.client = client
        self.items: list[ObstacleBody] = []
        if scenario is None:
            self.dimension = 3
            self.altitude = 0.0
        else:
            self.dimension = int(scenario.dimension)
            self.altitude = float(scenario.altitude)
            for j, o in enumerate(scenario.obstacles):
                self.items.append(self._build(j, o))
        self._moving = [b for b in self.items if b.moving]
        self.moving = bool(self._moving)
        self.body_ids = [b.body for b in self.items]
        self._points_t: float | None = None
        self._points = np.zeros((0, 3))

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self):
        return iter(self.items)

    # ----------------------------------------------------------------- build
    def _build(self, j: int, o: geo.Obstacle) -> ObstacleBody:
        c = self.client
        s = o.shape
        two_d = o.n == 2
        H = 2.0 * self.altitude if two_d else 0.0
        if two_d and H <= 0.0:
            raise ValueError(f"obstacles[{j}]: a 2-D scenario needs altitude > 0")
        base_quat = (0.0, 0.0, 0.0, 1.0)
        offset = (0.0, 0.0, 0.0)
        kw: dict = {}
        if isinstance(s, geo.Box):
            half = list(s.half) + ([0.5 * H] if two_d else [])
            kw = dict(shapeType=p.GEOM_BOX, halfExtents=half)
        elif isinstance(s, geo.Sphere):
            if two_d:
                kw = dict(shapeType=p.GEOM_CYLINDER, radius=s.radius, height=H)
            else:
                kw = dict(shapeType=p.GEOM_SPHERE, radius=s.radius)
        elif isinstance(s, geo.Cylinder):
            kw = dict(shapeType=p.GEOM_CYLINDER, radius=s.radius, height=H if two_d else s.height)
        elif isinstance(s, geo.Wall):
            nrm = tuple(s.normal) + ((0.0,) if two_d else ())
            pt = tuple(s.point) + ((0.0,) if two_d else ())
            kw = dict(
                shapeType=p.GEOM_BOX,
                halfExtents=[0.5 * WALL_EXTENT, 0.5 * WALL_EXTENT, 0.5 * WALL_THICKNESS],
            )
            base_quat = _quat_z_to(nrm)
            t = 0.5 * WALL_THICKNESS
            offset = (pt[0] - t * nrm[0], pt[1] - t * nrm[1], pt[2] - t * nrm[2])
        elif isinstance(s, geo.Polygon):
            return self._build_polygon(j, o, H)
        else:
            raise ValueError(f"obstacles[{j}]: shape {type(s).__name__} not supported")
        color = _COLORS[j % len(_COLORS)]
        col = p.createCollisionShape(**kw, physicsClientId=c)
        vkw = dict(kw)
        if vkw["shapeType"] == p.GEOM_CYLINDER:
            vkw["length"] = vkw.pop("height")
        vis = p.createVisualShape(**vkw, rgbaColor=color, physicsClientId=c)
        body = p.createMultiBody(0.0, col, vis, physicsClientId=c)
        item = ObstacleBody(j, o, body, self.altitude if two_d else None, base_quat, offset, False)
        item.moving = _is_moving(o)
        self._place(item, 0.0)
        return item

    def _build_polygon(self, j: int, o: geo.Obstacle, H: float) -> ObstacleBody:
        """A convex polygon is one convex-hull mesh; a non-convex one a body whose
        links are its triangles' prisms (Bullet meshes collide as convex hulls)."""
        c = self.client
        v = np.asarray(o.shape.vertices, dtype=float)
        tris = [tuple(range(len(v)))] if _is_convex(v) else _ear_clip(v)
        color = _COLORS[j % len(_COLORS)]
        cols, viss = [], []
        for tri in tris:
            pts = v[list(tri)]
            verts = [[x, y, z] for x, y in pts for z in (-0.5 * H, 0.5 * H)]
            cols.append(p.createCollisionShape(p.GEOM_MESH, vertices=verts, physicsClientId=c))
            viss.append(
                p.createVisualShape(
                    p.GEOM_MESH,
                    vertices=verts,
                    indices=_prism_indices(len(tri)),
                    rgbaColor=color,
                    physicsClientId=c,
                )
            )
        k = len(cols) - 1
        body = p.createMultiBody(
            0.0,
            cols[0],
            viss[0],
            linkMasses=[0.0] * k,
            linkCollisionShapeIndices=cols[1:],
            linkVisualShapeIndices=viss[1:],
            linkPositions=[[0, 0, 0]] * k,
            linkOrientations=[[0, 0, 0, 1]] * k,
            linkInertialFramePositions=[[0, 0, 0]] * k,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * k,
            linkParentIndices=[0] * k,
            linkJointTypes=[p.JOINT_FIXED] * k,
            linkJointAxis=[[0, 0, 1]] * k,
            physicsClientId=c,
        )
        item = ObstacleBody(j, o, body, self.altitude, (0.0, 0.0, 0.0, 1.0), (0, 0, 0), False)
        item.moving = _is_moving(o)
        self._place(item, 0.0)
        return item

    # ---------------------------------------------------------------- motion
    def _place(self, item: ObstacleBody, t: float) -> None:
        pos, q = item.pose(t)
        ox, oy, oz = item.base_offset
        if ox or oy or oz:  # walls: the slab sits behind the plane through the offset point
            qz = q
            cz, sz = qz[3] ** 2 - qz[2] ** 2, 2.0 * qz[2] * qz[3]  # cos, sin of yaw
            pos = (pos[0] + cz * ox - sz * oy, pos[1] + sz * ox + cz * oy, pos[2] + oz)
        # What the safety monitor's motion bound needs: the body's origin and its yaw half-angle.
        item.placed = (pos, q[2], q[3])
        q = _quat_mul(q, item.base_quat) if item.base_quat != _IDENTITY else _yaw_only(q)
        # Positional: keyword parsing costs ~0.3 us, and this runs every physics step.
        p.resetBasePositionAndOrientation(item.body, pos, q, self.client)

    def update(self, t: float) -> None:
        """Move every moving obstacle to its pose at time t."""
        if t == 0.0:
            for item in self.items:
                self._place(item, t)
            return
        place = self._place
        for item in self._moving:
            place(item, t)

    def points_at(self, t: float) -> np.ndarray:
        """Every obstacle's surface samples at t, stacked in scenario order, 3-D world
        (2-D obstacles lifted to their altitude). Cached for the last t: all vehicles'
        sensors share one evaluation."""
        if self._points_t != t:
            parts = []
            for ob in self.items:
                P, _ = ob.obstacle.sample(t)
                if P.shape[1] == 2:
                    P = np.column_stack([P, np.full(len(P), ob.z_lift)])
                parts.append(P)
            self._points = np.concatenate(parts) if parts else np.zeros((0, 3))
            self._points.setflags(write=False)
            self._points_t = t
        return self._points

    def bullet_pose(self, index: int) -> tuple[tuple, tuple]:
        """The Bullet body's pose as the engine has it (for tests and rendering)."""
        return p.getBasePositionAndOrientation(self.items[index].body, physicsClientId=self.client)


def _prism_indices(k: int) -> list[int]:
    """Triangle indices of a prism over a convex k-gon (vertices interleaved bottom/top)."""
    idx = []
    for i in range(1, k - 1):  # caps as fans
        idx += [0, 2 * (i + 1), 2 * i]
        idx += [1, 2 * i + 1, 2 * (i + 1) + 1]
    for i in range(k):  # sides
        a, b = 2 * i, 2 * ((i + 1) % k)
        idx += [a, b, a + 1, b, b + 1, a + 1]
    return idx
