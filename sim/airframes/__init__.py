"""Airframes as data: a TOML file of rotor and limit figures next to a URDF.

Mass and inertia are read from the URDF (the file PyBullet loads with
``URDF_USE_INERTIA_FROM_FILE``), so the controller and the physics share one
source. Everything else (rotor constants, motor lag, drag, limits, gains) is in
the TOML file. ``load_airframe("cf2x")`` loads a shipped airframe by name;
a path to any ``.toml`` file works too.
"""

from __future__ import annotations

import math
import pathlib
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Airframe", "AirframeError", "load_airframe", "AIRFRAME_DIR", "builtin_airframes"]

AIRFRAME_DIR = pathlib.Path(__file__).resolve().parent
G = 9.81


class AirframeError(ValueError):
    """A malformed airframe file; the message names the field."""


@dataclass(frozen=True)
class Limits:
    max_velocity_xy: float = 3.0
    max_velocity_up: float = 1.5
    max_velocity_down: float = 1.0
    max_accel_xy: float = 4.0
    max_accel_up: float = 4.0
    max_accel_down: float = 3.0
    max_tilt_deg: float = 35.0
    max_rate_rp_deg: float = 400.0
    max_rate_yaw_deg: float = 200.0
    takeoff_speed: float = 0.5
    land_speed: float = 0.3


@dataclass(frozen=True)
class Gains:
    """Loop gains in acceleration units (1/s, 1/s^2), hence airframe independent."""

    pos_p: tuple = (1.0, 1.0, 1.2)
    vel_p: tuple = (3.0, 3.0, 4.0)
    vel_i: tuple = (1.0, 1.0, 2.0)
    vel_d: tuple = (0.0, 0.0, 0.0)
    att_p: tuple = (8.0, 8.0, 3.0)
    rate_p: tuple = (25.0, 25.0, 12.0)
    rate_i: tuple = (5.0, 5.0, 2.0)
    rate_d: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Response:
    """The identified lag distance d(w) = w·lag + w²/(2·accel) per axis (``sim.identify``)."""

    lag_xy: float
    accel_xy: float
    lag_z: float
    accel_z: float


@dataclass(frozen=True)
class Airframe:
    """A quadrotor in X configuration, body frame FLU (x forward, y left, z up).

    Rotor i sits at ``motor_xy[i]`` and spins in direction ``motor_dir[i]``:
    +1 when its drag reaction torque on the body is about +z.
    Thrust f_i = kf·ω_i², yaw torque d_i·km·ω_i², ω in RPM.
    """

    name: str
    urdf: pathlib.Path
    mass: float
    inertia: tuple  # (Ixx, Iyy, Izz), principal axes = body axes
    arm: float
    kf: float
    km: float
    max_rpm: float
    idle_rpm: float
    motor_tau_up: float
    motor_tau_down: float
    drag_xy: float
    drag_z: float
    prop_radius: float
    ground_effect_coeff: float
    collision_radius: float
    battery_cells: int
    endurance: float
    limits: Limits = field(default_factory=Limits)
    response: Response | None = None  # [response], identified; None if never identified
    gains: Gains = field(default_factory=Gains)
    motor_xy: tuple = ()
    motor_dir: tuple = ()

    @property
    def weight(self) -> float:
        return self.mass * G

    @property
    def hover_rpm(self) -> float:
        return math.sqrt(self.weight / (4.0 * self.kf))

    def vehicle_response(self, dimension: int = 3):
        """The identified response as ``flightvf.vehicle_model.VehicleResponse``: the
        horizontal fit for a 2-D field, the worse axis of each figure for a 3-D one."""
        from flightvf.vehicle_model import VehicleResponse

        r = self.response
        if r is None:
            raise AirframeError(f"{self.name}: no [response]; run python -m sim.identify")
        lag, accel = r.lag_xy, r.accel_xy
        if dimension == 3:
            lag, accel = max(lag, r.lag_z), min(accel, r.accel_z)
        return VehicleResponse(
            lag=lag, accel=accel, speed_max=self.limits.max_velocity_xy,
            radius=self.collision_radius,
        )  # fmt: skip

    @property
    def max_thrust(self) -> float:
        """Total thrust with every rotor at max_rpm (N)."""
        return 4.0 * self.kf * self.max_rpm**2


def builtin_airframes() -> list[str]:
    return sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml"))


def _urdf_mass_inertia(path: pathlib.Path) -> tuple[float, tuple]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise AirframeError(f"urdf: cannot read {path}: {exc}") from exc
    inertial = root.find("link/inertial")
    if inertial is None:
        raise AirframeError(f"urdf: {path} has no link/inertial")
    mass = inertial.find("mass")
    inertia = inertial.find("inertia")
    if mass is None or inertia is None:
        raise AirframeError(f"urdf: {path} needs inertial/mass and inertial/inertia")
    m = float(mass.get("value"))
    J = tuple(float(inertia.get(k)) for k in ("ixx", "iyy", "izz"))
    for k in ("ixy", "ixz", "iyz"):
        if abs(float(inertia.get(k, "0"))) > 0.0:
            raise AirframeError(f"urdf: inertia.{k} must be 0 (body axes are principal)")
    if m <= 0 or min(J) <= 0:
        raise AirframeError(f"urdf: mass and inertia must be positive in {path}")
    return m, J


def _positive(data: dict, key: str, where: str = "") -> float:
    if key not in data:
        raise AirframeError(f"{where}{key}: missing")
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise AirframeError(f"{where}{key}: must be a positive number, got {v!r}")
    return float(v)


def load_airframe(name_or_path: str | pathlib.Path) -> Airframe:
    """Load a shipped airframe by name ("cf2x", "generic_quad") or a TOML file by path."""
    path = pathlib.Path(name_or_path)
    if path.suffix != ".toml":
        path = AIRFRAME_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise AirframeError(
                f"airframe: unknown name {name_or_path!r}; shipped: {builtin_airframes()}"
            )
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise AirframeError(f"airframe: cannot read {path}: {exc}") from exc
    if data.get("configuration", "x") != "x":
        raise AirframeError("configuration: only 'x' quadrotors are supported")
    urdf = path.parent / str(data.get("urdf", f"{path.stem}.urdf"))
    mass, inertia = _urdf_mass_inertia(urdf)
    num = {
        k: _positive(data, k)
        for k in (
            "arm",
            "kf",
            "km",
            "thrust_to_weight",
            "motor_tau_up",
            "motor_tau_down",
            "prop_radius",
            "collision_radius",
            "endurance",
        )
    }
    drag = {}
    for k in ("drag_xy", "drag_z", "ground_effect_coeff"):
        v = data.get(k, 0.0)
        if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise AirframeError(f"{k}: must be a number >= 0, got {v!r}")
        drag[k] = float(v)
    if num["thrust_to_weight"] <= 1.0:
        raise AirframeError("thrust_to_weight: must exceed 1 to fly")
    idle = float(data.get("idle_rpm_fraction", 0.2))
    if not 0.0 <= idle < 1.0 / math.sqrt(num["thrust_to_weight"]):
        raise AirframeError("idle_rpm_fraction: must be in [0, hover fraction)")
    lim_data = data.get("limits", {})
    gains_data = data.get("gains", {})
    try:
        limits = Limits(**{k: float(v) for k, v in lim_data.items()})
        gains = Gains(**{k: tuple(float(x) for x in v) for k, v in gains_data.items()})
    except TypeError as exc:
        raise AirframeError(f"limits/gains: {exc}") from exc
    for k, v in vars(limits).items():
        _positive({k: v}, k, "limits.")
    for k, v in vars(gains).items():
        if len(v) != 3 or any(not math.isfinite(x) or x < 0 for x in v):
            raise AirframeError(f"gains.{k}: must be three numbers >= 0")
    response = None
    if "response" in data:
        rd = data["response"]
        keys = ("lag_xy", "accel_xy", "lag_z", "accel_z")
        unknown = set(rd) - set(keys)
        if unknown:
            raise AirframeError(f"response.{sorted(unknown)[0]}: unknown key; known: {keys}")
        for k in keys:
            if k not in rd:
                raise AirframeError(f"response.{k}: is required")
            _positive(rd, k, "response.")
        response = Response(**{k: float(rd[k]) for k in keys})
    max_rpm = math.sqrt(num["thrust_to_weight"] * mass * G / (4.0 * num["kf"]))
    a = num["arm"] / math.sqrt(2.0)
    # X layout, FLU: front-left, back-left, back-right, front-right. Diagonal pairs spin
    # the same way, so yaw torque comes from speeding up one pair against the other.
    motor_xy = ((a, a), (-a, a), (-a, -a), (a, -a))
    motor_dir = (-1.0, 1.0, -1.0, 1.0)
    return Airframe(
        name=str(data.get("name", path.stem)),
        urdf=urdf,
        mass=mass,
        inertia=inertia,
        arm=num["arm"],
        kf=num["kf"],
        km=num["km"],
        max_rpm=max_rpm,
        idle_rpm=idle * max_rpm,
        motor_tau_up=num["motor_tau_up"],
        motor_tau_down=num["motor_tau_down"],
        drag_xy=drag["drag_xy"],
        drag_z=drag["drag_z"],
        prop_radius=num["prop_radius"],
        ground_effect_coeff=drag["ground_effect_coeff"],
        collision_radius=num["collision_radius"],
        battery_cells=int(data.get("battery_cells", 1)),
        endurance=num["endurance"],
        limits=limits,
        gains=gains,
        response=response,
        motor_xy=motor_xy,
        motor_dir=motor_dir,
    )
