"""PX4: custom_mode = main << 16 | sub << 24 (px4_custom_mode.h), the one place it is decoded."""

from __future__ import annotations

NAME = "px4"

MAIN = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
}
AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}

MAIN_AUTO = 4
MAIN_OFFBOARD = 6
SUB_TAKEOFF = 2
SUB_LOITER = 3
SUB_LAND = 6

CONTROL_MODE = "OFFBOARD"
# PX4's offboard-loss failsafe parks the vehicle here; we may re-enter OFFBOARD from it.
FAILSAFE_HOLD = "AUTO.LOITER"
MANUAL = frozenset({"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED"})


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(custom_mode: int) -> str:
    main, sub = decode(custom_mode)
    name = MAIN.get(main, f"MAIN{main}")
    if main == MAIN_AUTO:
        name += "." + AUTO_SUB.get(sub, f"SUB{sub}")
    return name


def is_mode(custom_mode: int, main: int, sub: int = 0) -> bool:
    """In main mode ``main`` (and sub mode ``sub`` unless it is 0)."""
    m, s = decode(custom_mode)
    return m == main and (sub == 0 or s == sub)


def in_control_mode(custom_mode: int) -> bool:
    return is_mode(custom_mode, MAIN_OFFBOARD)


def is_manual(name: str) -> bool:
    return name in MANUAL


def control_mode_params() -> tuple[int, int]:
    return MAIN_OFFBOARD, 0


def land_mode_params() -> tuple[int, int]:
    return MAIN_AUTO, SUB_LAND
