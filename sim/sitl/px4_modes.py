"""PX4 flight modes as they appear on MAVLink: custom_mode packing and base_mode flags.

PX4 (``src/modules/commander/px4_custom_mode.h``) packs its mode into the 32-bit
HEARTBEAT ``custom_mode`` as a union ``{uint16 reserved; uint8 main_mode; uint8 sub_mode}``
(little endian), so ``custom_mode = main << 16 | sub << 24``. Sub modes only mean
something for the AUTO main mode (and POSCTL's orbit).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

# PX4_CUSTOM_MAIN_MODE
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# PX4_CUSTOM_SUB_MODE_AUTO
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6
SUB_AUTO_FOLLOW_TARGET = 8
SUB_AUTO_PRECLAND = 9


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 mode: main mode, sub mode (0 when the main mode has none) and its QGC name."""

    main: int
    sub: int
    name: str

    @property
    def custom_mode(self) -> int:
        return pack_custom_mode(self.main, self.sub)


MANUAL = Px4Mode(MAIN_MANUAL, 0, "MANUAL")
ALTCTL = Px4Mode(MAIN_ALTCTL, 0, "ALTCTL")
POSCTL = Px4Mode(MAIN_POSCTL, 0, "POSCTL")
ACRO = Px4Mode(MAIN_ACRO, 0, "ACRO")
OFFBOARD = Px4Mode(MAIN_OFFBOARD, 0, "OFFBOARD")
STABILIZED = Px4Mode(MAIN_STABILIZED, 0, "STABILIZED")
AUTO_READY = Px4Mode(MAIN_AUTO, SUB_AUTO_READY, "AUTO.READY")
AUTO_TAKEOFF = Px4Mode(MAIN_AUTO, SUB_AUTO_TAKEOFF, "AUTO.TAKEOFF")
AUTO_LOITER = Px4Mode(MAIN_AUTO, SUB_AUTO_LOITER, "AUTO.LOITER")  # "Hold" in QGC
AUTO_MISSION = Px4Mode(MAIN_AUTO, SUB_AUTO_MISSION, "AUTO.MISSION")
AUTO_RTL = Px4Mode(MAIN_AUTO, SUB_AUTO_RTL, "AUTO.RTL")
AUTO_LAND = Px4Mode(MAIN_AUTO, SUB_AUTO_LAND, "AUTO.LAND")
AUTO_PRECLAND = Px4Mode(MAIN_AUTO, SUB_AUTO_PRECLAND, "AUTO.PRECLAND")
HOLD = AUTO_LOITER

ALL_MODES = (
    MANUAL,
    ALTCTL,
    POSCTL,
    ACRO,
    OFFBOARD,
    STABILIZED,
    AUTO_READY,
    AUTO_TAKEOFF,
    AUTO_LOITER,
    AUTO_MISSION,
    AUTO_RTL,
    AUTO_LAND,
    AUTO_PRECLAND,
)
_BY_KEY = {(m.main, m.sub): m for m in ALL_MODES}


def pack_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT custom_mode for a PX4 main/sub mode (``main << 16 | sub << 24``)."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub modes are bytes, got main={main} sub={sub}")
    return (main << 16) | (sub << 24)


def unpack_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from a HEARTBEAT custom_mode; the low 16 bits are reserved."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def lookup(main: int, sub: int = 0) -> Px4Mode | None:
    """The mode for a (main, sub) pair, or None for combinations PX4 does not have.

    A main mode without sub modes ignores the sub byte, as PX4 does for DO_SET_MODE.
    """
    if main != MAIN_AUTO:
        return _BY_KEY.get((main, 0))
    return _BY_KEY.get((main, sub))


def base_mode_flags(mode: Px4Mode, armed: bool) -> int:
    """HEARTBEAT base_mode as PX4 reports it for a multicopter."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    manual = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    stab = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    guided = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    auto = mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if mode.main in (MAIN_AUTO, MAIN_OFFBOARD):
        flags |= auto | stab | guided
    elif mode.main == MAIN_POSCTL:
        flags |= manual | stab | guided
    elif mode.main in (MAIN_ALTCTL, MAIN_STABILIZED, MAIN_MANUAL):
        flags |= manual | stab
    elif mode.main == MAIN_ACRO:
        flags |= manual
    return flags
