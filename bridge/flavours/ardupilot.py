"""ArduPilot Copter: custom_mode is the mode number itself."""

from __future__ import annotations

NAME = "ardupilot"

MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    9: "LAND",
}
GUIDED = 4
LAND = 9

CONTROL_MODE = "GUIDED"
FAILSAFE_HOLD = None  # no failsafe we re-enter GUIDED from
# LOITER is a pilot's position hold on Copter (PX4's failsafe hold is AUTO.LOITER).
MANUAL = frozenset({"STABILIZE", "ALT_HOLD", "LOITER", "ACRO"})


def mode_name(custom_mode: int) -> str:
    return MODES.get(custom_mode, f"MODE{custom_mode}")


def is_mode(custom_mode: int, mode: int, _sub: int = 0) -> bool:
    return custom_mode == mode


def in_control_mode(custom_mode: int) -> bool:
    return custom_mode == GUIDED


def is_manual(name: str) -> bool:
    return name in MANUAL


def control_mode_params() -> tuple[int, int]:
    return GUIDED, 0


def land_mode_params() -> tuple[int, int]:
    return LAND, 0


def custom_mode(mode: int, _sub: int = 0) -> int:
    return mode
