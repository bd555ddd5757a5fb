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
import zlib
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
    # Read by MAVSDK's action plugin (get/set_return_to_launch_altitude, maximum speed).
    ParamDef("RTL_RETURN_ALT", REAL32, 60.0, 0.0, 150.0, "RTL return altitude [m] (not flown)"),
    ParamDef("RTL_DESCEND_ALT", REAL32, 30.0, 2.0, 100.0, "RTL loiter altitude [m] (not flown)"),
    ParamDef("MPC_XY_CRUISE", REAL32, 5.0, 3.0, 20.0, "mission cruise speed [m/s] (reported)"),
    ParamDef("NAV_ACC_RAD", REAL32, 0.5, 0.05, 200.0, "mission acceptance radius [m]"),
    ParamDef("MIS_TKO_LAND_REQ", INT32, 0, 0, 5, "mission takeoff/landing required (none)"),
    # Read at connection by MAVSDK's telemetry plugin (calibration health, HITL) and by
    # QGroundControl (PX4's mavlink_parameters.cpp: "parameters QGC can't tolerate not
    # finding"). Values are a calibrated PX4 SITL's.
    ParamDef("SYS_HITL", INT32, 0, 0, 0, "hardware in the loop (off)"),
    ParamDef("SYS_AUTOSTART", INT32, 4001, 0, 9999999, "airframe (generic quadrotor x)"),
    ParamDef("SYS_PARAM_VER", INT32, 1, 0, 1000, "parameter version"),
    ParamDef("MAV_TYPE", INT32, 2, 0, 50, "MAV_TYPE_QUADROTOR"),
    ParamDef("CAL_ACC0_ID", INT32, 1310988, 0, 2**31 - 1, "accelerometer 0 (calibrated)"),
    ParamDef("CAL_GYRO0_ID", INT32, 1310988, 0, 2**31 - 1, "gyroscope 0 (calibrated)"),
    ParamDef("CAL_MAG0_ID", INT32, 197388, 0, 2**31 - 1, "magnetometer 0 (calibrated)"),
    ParamDef("CAL_MAG0_ROT", INT32, 0, -1, 40, "magnetometer 0 rotation"),
    ParamDef("CAL_MAG1_ID", INT32, 0, 0, 2**31 - 1, "magnetometer 1 (none)"),
    ParamDef("CAL_MAG1_ROT", INT32, -1, -1, 40, "magnetometer 1 rotation"),
    ParamDef("CAL_MAG2_ID", INT32, 0, 0, 2**31 - 1, "magnetometer 2 (none)"),
    ParamDef("CAL_MAG2_ROT", INT32, -1, -1, 40, "magnetometer 2 rotation"),
    ParamDef("CAL_MAG3_ID", INT32, 0, 0, 2**31 - 1, "magnetometer 3 (none)"),
    ParamDef("CAL_MAG3_ROT", INT32, -1, -1, 40, "magnetometer 3 rotation"),
    ParamDef("SENS_BOARD_ROT", INT32, 0, 0, 40, "board rotation"),
    ParamDef("SENS_BOARD_X_OFF", REAL32, 0.0, -180.0, 180.0, "board roll offset [deg]"),
    ParamDef("SENS_BOARD_Y_OFF", REAL32, 0.0, -180.0, 180.0, "board pitch offset [deg]"),
    ParamDef("SENS_BOARD_Z_OFF", REAL32, 0.0, -180.0, 180.0, "board yaw offset [deg]"),
    ParamDef("SENS_DPRES_OFF", REAL32, 0.0, -1000.0, 1000.0, "airspeed offset (none)"),
    ParamDef("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "battery low threshold"),
    ParamDef("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.5, "battery critical threshold"),
    ParamDef("BAT_EMERGEN_THR", REAL32, 0.05, 0.03, 0.5, "battery emergency threshold"),
    ParamDef("TRIG_MODE", INT32, 0, 0, 4, "camera trigger (off)"),
    ParamDef("UAVCAN_ENABLE", INT32, 0, 0, 0, "UAVCAN (off)"),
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
READ_ONLY = {
    "MAV_SYS_ID",
    "SYSID_THISMAV",
    "NAV_DLL_ACT",
    "MPC_TKO_SPEED",
    "MPC_LAND_SPEED",
    "SYS_HITL",
    "UAVCAN_ENABLE",
}
HASH_PARAM = "_HASH_CHECK"  # PX4: the list's hash, for a ground station's cache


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

    def hash(self) -> int:
        """A 32-bit hash of every name and value (PX4's param_hash_check, in spirit:
        it changes when any value does)."""
        h = 0
        for name in self._order:
            h = zlib.crc32(name.encode() + struct.pack("<d", self._values[name]), h)
        return h

    def hash_message(self) -> mavlink.MAVLink_param_value_message:
        """PARAM_VALUE "_HASH_CHECK": UINT32 hash, bytewise in the float, index -1 (PX4;
        the field is uint16, so -1 travels as 65535)."""
        wire = struct.unpack("<f", struct.pack("<I", self.hash()))[0]
        return mavlink.MAVLink_param_value_message(
            HASH_PARAM.encode(), wire, mavlink.MAV_PARAM_TYPE_UINT32, len(self._order), 0xFFFF
        )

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
