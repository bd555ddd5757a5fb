"""The parameter protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE).

Only parameters the simulated autopilot actually uses exist. Each has a MAVLink type,
a default, and a valid range; a PARAM_SET outside the range (or NaN) is refused and
answered with the unchanged value, as PX4 does.

Integer parameters travel in PARAM_VALUE's float field. PX4 copies the int32 bytes into
the float ("bytewise", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts
the value ("C cast", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST). Both are supported
and the AUTOPILOT_VERSION capability bits say which one is in use.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

BYTEWISE = "bytewise"
C_CAST = "c_cast"


class ParamError(ValueError):
    """A parameter that does not exist or a value it cannot take."""


@dataclass(frozen=True)
class ParamDef:
    """One parameter: name (at most 16 characters), MAVLink type, default, range, meaning."""

    name: str
    type: int
    default: float
    minimum: float
    maximum: float
    doc: str = ""

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter name {self.name!r} is longer than 16 characters")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"default of {self.name} outside [{self.minimum}, {self.maximum}]")


# PX4 names, defaults and units (the PX4 parameter reference). Velocity limits are the
# ones PX4 applies to offboard velocity setpoints as well.
PX4_PARAMS = (
    ParamDef("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 80.0, "takeoff altitude above home [m]"),
    ParamDef("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "offboard loss timeout [s]"),
    ParamDef(
        "COM_OBL_RC_ACT",
        INT32,
        0,
        0,
        5,
        "offboard loss action after COM_FAIL_ACT_T: 0 position, 1 altitude, 2 manual "
        "(no RC in this simulator: these fall back to land), 3 return, 4 land, 5 hold",
    ),
    ParamDef("COM_FAIL_ACT_T", REAL32, 5.0, 0.0, 25.0, "hold time before a failsafe action [s]"),
    ParamDef("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto-disarm delay after landing [s]"),
    ParamDef("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 60.0, "auto-disarm if no takeoff [s]"),
    ParamDef("COM_RC_IN_MODE", INT32, 4, 0, 4, "RC input mode (4: no RC, as here)"),
    ParamDef("NAV_DLL_ACT", INT32, 0, 0, 0, "datalink loss action (disabled)"),
    ParamDef("MPC_XY_VEL_MAX", REAL32, 12.0, 0.0, 20.0, "horizontal velocity limit [m/s]"),
    ParamDef("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.1, 8.0, "ascent velocity limit [m/s]"),
    ParamDef("MPC_Z_VEL_MAX_DN", REAL32, 1.5, 0.1, 4.0, "descent velocity limit [m/s]"),
    ParamDef("MPC_TKO_SPEED", REAL32, 1.5, 0.1, 5.0, "takeoff climb rate [m/s] (airframe's)"),
    ParamDef("MPC_LAND_SPEED", REAL32, 0.7, 0.1, 3.0, "landing descent rate [m/s] (airframe's)"),
    ParamDef("MAV_SYS_ID", INT32, 1, 1, 250, "system id (read only here)"),
)

# ArduPilot Copter names and units (cm, cm/s), as the ArduPilot parameter reference has them.
ARDUPILOT_PARAMS = (
    ParamDef("GUID_TIMEOUT", REAL32, 3.0, 0.1, 5.0, "GUIDED velocity/accel command timeout [s]"),
    ParamDef("PILOT_TKOFF_ALT", REAL32, 0.0, 0.0, 1000.0, "pilot takeoff altitude [cm]"),
    ParamDef("WPNAV_SPEED", REAL32, 1000.0, 10.0, 2000.0, "horizontal speed [cm/s]"),
    ParamDef("WPNAV_SPEED_UP", REAL32, 250.0, 10.0, 1000.0, "climb speed [cm/s]"),
    ParamDef("WPNAV_SPEED_DN", REAL32, 150.0, 10.0, 500.0, "descent speed [cm/s]"),
    ParamDef("LAND_SPEED", REAL32, 50.0, 30.0, 200.0, "final landing speed [cm/s]"),
    ParamDef("DISARM_DELAY", INT32, 10, 0, 127, "auto-disarm delay on the ground [s]"),
    ParamDef("SYSID_THISMAV", INT32, 1, 1, 255, "system id (read only here)"),
)

# Identity, and figures the airframe fixes (reported, not settable).
READ_ONLY = {"MAV_SYS_ID", "SYSID_THISMAV", "NAV_DLL_ACT", "MPC_TKO_SPEED", "MPC_LAND_SPEED"}


def encode_value(value: float, ptype: int, encoding: str) -> float:
    """The float that carries ``value`` in PARAM_VALUE / PARAM_SET."""
    if ptype == REAL32 or encoding == C_CAST:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode_value(wire: float, ptype: int, encoding: str) -> float:
    """The value carried by a PARAM_SET float (inverse of :func:`encode_value`)."""
    if ptype == REAL32:
        return float(wire)
    if encoding == C_CAST:
        if not math.isfinite(wire):
            raise ParamError("integer parameter set to a non-finite value")
        return float(round(wire))
    return float(struct.unpack("<i", struct.pack("<f", wire))[0])


class ParamStore:
    """The parameters of one vehicle, in a fixed order (PARAM_VALUE param_index)."""

    def __init__(self, defs: tuple[ParamDef, ...], encoding: str = BYTEWISE) -> None:
        if encoding not in (BYTEWISE, C_CAST):
            raise ValueError(f"unknown parameter encoding {encoding!r}")
        self.encoding = encoding
        self._defs = {d.name: d for d in defs}
        self._order = [d.name for d in defs]
        self._values = {d.name: float(d.default) for d in defs}

    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        return list(self._order)

    def get(self, name: str) -> float:
        if name not in self._values:
            raise ParamError(f"no parameter {name!r}")
        return self._values[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._order):
            raise ParamError(f"no parameter at index {index}")
        return self._order[index]

    def definition(self, name: str) -> ParamDef:
        if name not in self._defs:
            raise ParamError(f"no parameter {name!r}")
        return self._defs[name]

    def set(self, name: str, value: float, *, force: bool = False) -> float:
        """Set a value (checked against the range); returns the stored value."""
        d = self.definition(name)
        if name in READ_ONLY and not force:
            raise ParamError(f"{name} is read only")
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if d.type == INT32 and value != round(value):
            raise ParamError(f"{name} is an integer parameter, got {value}")
        if not d.minimum <= value <= d.maximum:
            raise ParamError(f"{name}={value} outside [{d.minimum}, {d.maximum}]")
        self._values[name] = value
        return value

    def set_wire(self, name: str, wire_value: float, wire_type: int) -> float:
        """Apply a PARAM_SET (value as it came on the wire)."""
        d = self.definition(name)
        if wire_type not in (d.type, 0):
            # A client that sends the wrong type is confused about the encoding; refuse.
            raise ParamError(f"{name} has type {d.type}, PARAM_SET said {wire_type}")
        return self.set(name, decode_value(wire_value, d.type, self.encoding))

    def value_message(self, name: str) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE for one parameter."""
        d = self.definition(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"),
            encode_value(self._values[name], d.type, self.encoding),
            d.type,
            len(self._order),
            self.index(name),
        )
