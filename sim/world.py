"""The aviary: a PyBullet world with a ground plane, vehicles and obstacles.

Simulated time advances only in :meth:`World.step`; a run goes as fast as the
CPU allows, or paced to ``realtime_factor`` × wall-clock time. Physics runs at
a fixed step (240 Hz by default) with the inner loop of every vehicle every
step. The world frame is ENU (z up). Bullet's default linear and angular
damping are switched off: drag is the vehicle model's. Given a seed, a run is
deterministic bit for bit (one random generator per vehicle, spawned from it).
"""

from __future__ import annotations

import math
import pathlib
import struct
import time
from collections.abc import Callable

import numpy as np
import pybullet as p

from sim import fleet
from sim.airframes import Airframe, load_airframe
from sim.drone import Vehicle
from sim.obstacles import ObstacleSet
from sim.safety import SafetyMonitor
from sim.sensors import (
    LidarConfig,
    Observations,
    ObstacleSensing,
    RangefinderConfig,
    StateNoise,
    VehicleSensors,
)
from sim.state import rpy_to_quat
from sim.wind import Wind, WindField

__all__ = ["World", "resolve_scenario"]


class World:
    """A simulated world with ``n_vehicles`` quadrotors of one airframe.

    Vehicles start on the ground, disarmed, ``spacing`` m apart along x from the
    scenario's start (x, y) (or the origin), unless ``positions`` (a list of
    (x, y, z) or (x, y, z, yaw)) says where. ``airborne=True`` starts them armed
    and holding those positions with the rotors at hover speed.
    ``ground=False`` removes the ground plane (for scenarios that use z < 0).
    ``compiled=True`` (default, if numba is installed) steps the inner loops, rotors and
    rotor drag of all vehicles in one compiled call (`sim.fleet`); ``False`` runs the
    Python reference (`Vehicle._pre_step`), the same arithmetic.
    """

    def __init__(
        self,
        scenario=None,
        n_vehicles: int = 1,
        airframe: str | Airframe = "cf2x",
        dt: float = 1.0 / 240.0,
        seed: int = 0,
        gui: bool = False,
        *,
        positions=None,
        spacing: float = 0.5,
        airborne: bool = False,
        realtime_factor: float | None = None,
        state_noise: StateNoise | None = None,
        obstacle_sensing: ObstacleSensing | None = None,
        lidar: LidarConfig | None = None,
        depth_camera=None,  # sim.depth_camera.DepthCameraConfig | None
        rangefinders: RangefinderConfig | None = None,
        drag: bool = True,
        ground_effect: bool = False,
        ground: bool = True,
        safety_margin: float = 100.0,
        wind: Wind | None = None,
        compiled: bool = True,
    ) -> None:
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles: must be >= 1, got {n_vehicles}")
        if not (math.isfinite(dt) and 0.0 < dt <= 0.05):
            raise ValueError(f"dt: must be in (0, 0.05] s, got {dt}")
        if realtime_factor is not None and not (realtime_factor > 0.0):
            raise ValueError(f"realtime_factor: must be > 0, got {realtime_factor}")
        self.scenario = resolve_scenario(scenario)
        self.airframe = airframe if isinstance(airframe, Airframe) else load_airframe(airframe)
        self.dt = float(dt)
        self.seed = seed
        self.realtime_factor = realtime_factor
        self.state_noise = state_noise or StateNoise()
        self.obstacle_sensing = obstacle_sensing or ObstacleSensing()
        self.lidar_config = lidar
        self._drag = drag
        self._ground_effect = ground_effect
        # Controller state, rotor speeds, inputs and wrench of every vehicle, one row each
        # (sim.fleet.ROW); the named slices are views of it.
        S = self._fleet_state = np.zeros((n_vehicles, fleet.ROW))
        self._ctl_state = S[:, : fleet.NX]
        self._rpm = S[:, fleet.ROW_RPM : fleet.ROW_RPM + 4]
        # The wrenches as (force, torque) pairs: tolist() hands each call its 3-list.
        self._wrench_pairs = S[:, fleet.ROW_OUT : fleet.ROW_OUT + 6].reshape(n_vehicles, 2, 3)
        # Bullet's state goes straight into the rows: one pack_into per vehicle per step, at
        # these byte offsets (cheaper than a list turned into an array each step).
        self._state_bytes = memoryview(S).cast("B")
        self._pack_in = struct.Struct(f"{fleet.IN_COLS}d").pack_into
        self._in_offsets = [(i * fleet.ROW + fleet.ROW_IN) * S.itemsize for i in range(n_vehicles)]
        self._fleet_inputs: np.ndarray | None = None  # S once it holds a step's inputs (safety)
        self._fleet_params = (
            fleet.fleet_params(self.airframe, self.dt, drag)
            if compiled and fleet.AVAILABLE
            else None
        )
        self.t = 0.0
        self.n_steps = 0
        self._wall0: float | None = None
        self._t_wall0 = 0.0
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        try:
            c = self.client
            p.resetSimulation(physicsClientId=c)
            p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
            p.setTimeStep(self.dt, physicsClientId=c)
            p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
            if gui:
                p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=c)
            self.ground_z = 0.0 if ground else None
            self.plane = None
            if ground:
                shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
                vis = p.createVisualShape(
                    p.GEOM_BOX,
                    halfExtents=[50, 50, 0.001],
                    rgbaColor=[0.85, 0.85, 0.8, 1],
                    physicsClientId=c,
                )
                self.plane = p.createMultiBody(0.0, shape, vis, physicsClientId=c)
            ss = np.random.SeedSequence(seed)
            child = ss.spawn(n_vehicles + 2)
            self.rng = np.random.default_rng(child[-2])
            self.wind = (
                None if wind is None else WindField(wind, self.dt, np.random.default_rng(child[-1]))
            )
            self.vehicles: list[Vehicle] = []
            for i, pose in enumerate(self._initial_poses(n_vehicles, positions, spacing, airborne)):
                self.vehicles.append(self._spawn(i, pose, np.random.default_rng(child[i])))
            if airborne:
                for v in self.vehicles:
                    v.landed = False
                    v.arm()
                    v.motors.reset(self.airframe.hover_rpm)
            # What the compiled step's loop needs of each vehicle, built once.
            self._rows = [(v, v.body, o) for v, o in zip(self.vehicles, self._in_offsets)]
            self.obstacles = ObstacleSet(self.scenario, self.client)
            self.obstacles.update(0.0)
            self.safety = SafetyMonitor(self, margin=safety_margin)
            self._sensors = [
                VehicleSensors(self, v, self.obstacle_sensing, lidar, depth_camera, rangefinders)
                for v in self.vehicles
            ]
            self.safety.update(0.0)
        except BaseException:
            self.close()  # do not leak a physics server on a bad argument
            raise

    # ---------------------------------------------------------------- setup
    def _initial_poses(self, n, positions, spacing, airborne):
        if positions is not None:
            if len(positions) != n:
                raise ValueError(f"positions: need {n} entries, got {len(positions)}")
            poses = []
            for k, q in enumerate(positions):
                q = [float(x) for x in q]
                if len(q) not in (3, 4) or not all(math.isfinite(x) for x in q):
                    raise ValueError(f"positions[{k}]: need finite (x, y, z[, yaw])")
                poses.append((q[0], q[1], q[2], q[3] if len(q) == 4 else 0.0))
            return poses
        x0, y0 = 0.0, 0.0
        if self.scenario is not None:
            x0, y0 = float(self.scenario.start[0]), float(self.scenario.start[1])
        z = self._altitude() if airborne else None
        return [(x0 + i * spacing, y0, z, 0.0) for i in range(n)]

    def _altitude(self) -> float:
        sc = self.scenario
        if sc is not None and sc.dimension == 2:
            return float(sc.altitude)
        if sc is not None:
            return float(sc.start[2])
        return 1.0

    def _spawn(self, index: int, pose, rng) -> Vehicle:
        c = self.client
        af = self.airframe
        x, y, z, yaw = pose
        body = p.loadURDF(
            str(pathlib.Path(af.urdf)),
            basePosition=[x, y, 10.0 + index],
            baseOrientation=rpy_to_quat(0.0, 0.0, yaw),
            flags=p.URDF_USE_INERTIA_FROM_FILE | p.URDF_USE_IMPLICIT_CYLINDER,
            physicsClientId=c,
        )
        p.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        aabb_lo, _ = p.getAABB(body, -1, physicsClientId=c)
        rest = 10.0 + index - aabb_lo[2]
        ground = 0.0 if self.ground_z is None else self.ground_z
        if z is None:
            z = ground + rest
        p.resetBasePositionAndOrientation(
            body, [x, y, z], rpy_to_quat(0.0, 0.0, yaw), physicsClientId=c
        )
        v = Vehicle(
            index,
            af,
            body,
            c,
            self.dt,
            rest,
            rng,
            self.state_noise,
            drag=self._drag,
            ground_effect=self._ground_effect,
            ground_z=self.ground_z,
            row=self._fleet_state[index],
        )
        v.landed = z <= ground + rest + 0.01
        return v

    # ------------------------------------------------------------- stepping
    def step(self, n: int = 1, after_step: Callable[[float], None] | None = None) -> None:
        """Advance the simulation by n physics steps (n·dt simulated seconds).

        ``after_step(t)`` is called after each of them (the world then as ``step(1)``
        leaves it): ``n`` steps with it are ``n`` calls of ``step(1)`` each followed by
        ``after_step(t)``, without setting the loop up ``n`` times (the SITL's lockstep
        tick: its vehicle endpoints and ground truth after every physics step)."""
        if self._fleet_params is None:
            self._step_reference(n, after_step)
            return
        c = self.client
        vehicles = self.vehicles
        obstacles = self.obstacles
        safety = self.safety
        dt = self.dt
        pace = self.realtime_factor
        if pace is not None and self._wall0 is None:
            self._wall0, self._t_wall0 = time.perf_counter(), self.t
        stepSimulation = p.stepSimulation
        force, torque, world_frame = p.applyExternalForce, p.applyExternalTorque, p.WORLD_FRAME
        gp, gv = p.getBasePositionAndOrientation, p.getBaseVelocity
        pack, mem = self._pack_in, self._state_bytes
        wind = self.wind
        P, S, pairs = self._fleet_params, self._fleet_state, self._wrench_pairs
        fleet_step = fleet.fleet_step
        winds = S[:, fleet.ROW_TAIL + 3 : fleet.ROW_TAIL + 6]  # every vehicle's, one write
        moving = obstacles.moving
        safe = safety.active
        sensing = [s for s in self._sensors if s.active]
        # A sensor does something only in steps its periods divide: the others skip the
        # call (its count, _k, is the world's step count, set before each call).
        periods = sorted({q for s in sensing for q in s.periods})
        rows = self._rows
        # The noise settings and dt are the world's: every vehicle samples its estimate
        # in the same steps (Vehicle._pre_step's count, kept here once).
        period = vehicles[0]._est_period
        k = self.n_steps
        for _ in range(n):
            if wind is not None:
                w = wind.step()
                winds[:] = w  # what each Vehicle.wind setter would write, for all at once
                for v in vehicles:
                    v._wind = w
            for v, b, off in rows:
                pos, q = gp(b, c)  # positional: keyword parsing costs ~0.3 us a call
                lin, ang = gv(b, c)
                v._pos, v._quat, v._lin, v._ang = pos, q, lin, ang
                pack(mem, off, *pos, *q, *lin, *ang)
                pz = pos[2]
                if pz > v._clear_above:
                    v._rest_time = 0.0
                elif not v._landed or pz > v._airborne_z:
                    v._landing_logic(pz, lin[0], lin[1], lin[2])
            k += 1
            if k % period == 0:
                for v in vehicles:
                    v._sample_estimate()
            self._fleet_inputs = S
            fleet_step(P, S)
            for (v, b, _), (f, tq) in zip(rows, pairs.tolist()):
                force(b, -1, f, v._pos, world_frame, c)
                torque(b, -1, tq, world_frame, c)
            self.n_steps = k
            t = k * dt
            if moving:
                obstacles.update(t)
            stepSimulation(c)
            self.t = t
            for v in vehicles:
                v.t = t
            if safe:
                safety.update(t)
            for q in periods:
                if k % q == 0:
                    for s in sensing:
                        s._k = k - 1
                        s.update(t)
                    break
            if pace is not None:
                ahead = (t - self._t_wall0) / pace - (time.perf_counter() - self._wall0)
                if ahead > 0.0:
                    time.sleep(ahead)
            if after_step is not None:
                for v in vehicles:
                    v._steps = k
                for s in sensing:
                    s._k = k
                after_step(t)
        for v in vehicles:
            v._steps = k  # what Vehicle._pre_step would have counted
        for s in sensing:
            s._k = k

    def _step_reference(self, n: int, after_step: Callable[[float], None] | None = None) -> None:
        """World.step with the Python reference of the inner loop (``compiled=False``)."""
        c = self.client
        vehicles = self.vehicles
        obstacles = self.obstacles
        safety = self.safety
        sensors = self._sensors
        dt = self.dt
        pace = self.realtime_factor
        if pace is not None and self._wall0 is None:
            self._wall0, self._t_wall0 = time.perf_counter(), self.t
        stepSimulation = p.stepSimulation
        wind = self.wind
        moving = obstacles.moving
        safe = safety.active
        sensing = [s for s in sensors if s.active]
        for _ in range(n):
            if wind is not None:
                w = wind.step()
                for v in vehicles:
                    v.wind = w
            for v in vehicles:
                v._pre_step()
            self.n_steps += 1
            t = self.n_steps * dt
            if moving:
                obstacles.update(t)
            stepSimulation(c)
            self.t = t
            for v in vehicles:
                v.t = t
            if safe:
                safety.update(t)
            for s in sensing:
                s.update(t)
            if pace is not None:
                ahead = (t - self._t_wall0) / pace - (time.perf_counter() - self._wall0)
                if ahead > 0.0:
                    time.sleep(ahead)
            if after_step is not None:
                after_step(t)

    def run(self, duration: float) -> None:
        """Step for ``duration`` simulated seconds."""
        self.step(max(0, round(duration / self.dt)))

    def set_realtime_factor(self, factor: float | None) -> None:
        """Pace to factor × real time (None: as fast as possible)."""
        if factor is not None and not factor > 0.0:
            raise ValueError("realtime_factor: must be > 0")
        self.realtime_factor = factor
        self._wall0 = None

    # ---------------------------------------------------------- observation
    @property
    def sensors(self) -> list[VehicleSensors]:
        """Each vehicle's obstacle sensors (settings, ``dropped`` counts)."""
        return list(self._sensors)

    def obstacle_observations(self, i: int) -> Observations:
        """Observations made by vehicle i's sensors since the previous call."""
        return self._sensors[i].take()

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass


def resolve_scenario(scenario):
    """A Scenario as given, or loaded from a path (``.toml``) or a builtin name."""
    if scenario is None or not isinstance(scenario, (str, pathlib.Path)):
        return scenario
    from flightvf import scenario as scn  # noqa: PLC0415

    path = pathlib.Path(scenario)
    if path.suffix == ".toml" or path.exists():
        return scn.load_scenario(path)
    return scn.builtin(str(scenario))
