"""Who is on the other end: the autopilot's heartbeat, its flavour, our own ids."""

from __future__ import annotations

from dataclasses import dataclass

from bridge.flavours import ARDUPILOT, PX4
from bridge.wire import LinkError, mavlink

# Our own identity on the link: an onboard computer (MAVSDK uses a similar pair).
COMMANDER_SYSTEM_ID = 245
COMMANDER_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


@dataclass(frozen=True)
class VehicleIdentity:
    """Who answered the heartbeat wait."""

    system_id: int
    component_id: int
    autopilot: int  # MAV_AUTOPILOT_*
    vehicle_type: int  # MAV_TYPE_*
    flavour: str  # "px4" | "ardupilot"


def flavour_from_heartbeat(autopilot: int) -> str:
    """PX4 or ArduPilot from HEARTBEAT.autopilot; anything else is refused by name."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    name = mavlink.enums["MAV_AUTOPILOT"].get(autopilot)
    label = name.name if name is not None else str(autopilot)
    raise LinkError(
        f"autopilot {label} is neither PX4 nor ArduPilot; "
        "pass --autopilot px4|ardupilot to force one"
    )


def is_autopilot_heartbeat(msg: object, system_id: int | None = None) -> bool:
    """A vehicle's autopilot heartbeat: not a GCS, not an onboard computer, not a sensor."""
    if msg.get_type() != "HEARTBEAT":
        return False
    if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
        return False
    if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
        return False
    src = msg.get_srcSystem()
    if system_id is not None and src != system_id:
        return False
    return msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1


def identity_from_heartbeat(hb: object, flavour: str | None = None) -> VehicleIdentity:
    fl = flavour if flavour is not None else flavour_from_heartbeat(hb.autopilot)
    return VehicleIdentity(
        system_id=hb.get_srcSystem(),
        component_id=hb.get_srcComponent(),
        autopilot=hb.autopilot,
        vehicle_type=hb.type,
        flavour=fl,
    )
