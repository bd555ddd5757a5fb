"""Telemetry rates requested by name, the MAVSDK way (``set_rate_position(hz)`` and friends).

``request_rates(link, system_id, position=50, attitude=20)`` sends one
MAV_CMD_SET_MESSAGE_INTERVAL per stream named; the names are MAVSDK's telemetry
streams, mapped here (the one place) to the MAVLink messages that carry them.
Best effort: the vehicle's ACKs are not awaited (a vehicle that streams anyway is fine).
"""

from __future__ import annotations

from bridge.connection import Link, mavlink

STREAM_MESSAGES = {
    "position": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "attitude": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "landed_state": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "health": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "global_position": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
}


def request_rates(link: Link, system_id: int, component_id: int = 1, **rates_hz: float) -> None:
    """Ask for each named stream at its rate in Hz; an unknown name is a TypeError."""
    unknown = set(rates_hz) - set(STREAM_MESSAGES)
    if unknown:
        raise TypeError(f"unknown telemetry stream(s): {', '.join(sorted(unknown))}")
    for name, hz in rates_hz.items():
        if not hz > 0:
            raise ValueError(f"stream {name}: rate must be > 0 Hz, got {hz!r}")
        link.mav.command_long_send(
            system_id, component_id, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(STREAM_MESSAGES[name]), 1e6 / hz, 0, 0, 0, 0, 0,
        )  # fmt: skip


def request_home(link: Link, system_id: int, component_id: int = 1) -> None:
    """Ask once for HOME_POSITION (the takeoff altitude is relative to it on PX4)."""
    link.mav.command_long_send(
        system_id, component_id, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
        float(mavlink.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
