"""Autopilot flavours: one module per autopilot with its mode table, decoding and control mode.

Each flavour module (:mod:`bridge.flavours.px4`, :mod:`bridge.flavours.ardupilot`)
offers the same names, so the commander asks "is this our control mode" or "what is
this mode called" without knowing which autopilot it talks to:

- ``NAME``; ``CONTROL_MODE`` (the name of the mode we fly in);
- ``mode_name(custom_mode) -> str``;
- ``in_control_mode(custom_mode) -> bool``;
- ``is_manual(name) -> bool`` (a pilot took over);
- ``control_mode_params()`` / ``land_mode_params()``: DO_SET_MODE params 2, 3.
"""

from __future__ import annotations

from types import ModuleType

from bridge.flavours import ardupilot, px4

PX4 = px4.NAME
ARDUPILOT = ardupilot.NAME
FLAVOURS = (PX4, ARDUPILOT)
_BY_NAME = {PX4: px4, ARDUPILOT: ardupilot}


def flavour(name: str) -> ModuleType:
    """The flavour module for ``name`` ("px4" | "ardupilot")."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(
            f"unknown autopilot flavour {name!r} (one of {', '.join(FLAVOURS)})"
        ) from None


def mode_name(name: str, custom_mode: int) -> str:
    """Human-readable flight mode of HEARTBEAT.custom_mode; the raw number for others."""
    module = _BY_NAME.get(name)
    return module.mode_name(custom_mode) if module is not None else str(custom_mode)
