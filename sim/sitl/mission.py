"""The mission protocol, minimally: the vehicle has no mission and says so.

Ground stations (QGroundControl, MAVProxy) download the mission, fence and rally
lists while connecting and wait until the download ends. Answering
MISSION_REQUEST_LIST with MISSION_COUNT(count=0) ends it at once. Uploads of an empty
list and MISSION_CLEAR_ALL are acknowledged; a non-empty upload is refused with
MAV_MISSION_UNSUPPORTED (this simulator flies offboard, not missions).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink


class MissionResponder:
    """Replies for mission micro-service messages (addressed back to the sender)."""

    def handle(self, msg) -> list:
        kind = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_REQUEST_LIST":
            return [mavlink.MAVLink_mission_count_message(src_sys, src_comp, 0, mtype)]
        if kind == "MISSION_COUNT":
            result = (
                mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
            )
            return [mavlink.MAVLink_mission_ack_message(src_sys, src_comp, result, mtype)]
        if kind == "MISSION_CLEAR_ALL":
            return [
                mavlink.MAVLink_mission_ack_message(
                    src_sys, src_comp, mavlink.MAV_MISSION_ACCEPTED, mtype
                )
            ]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            # No item exists at any index.
            return [
                mavlink.MAVLink_mission_ack_message(
                    src_sys, src_comp, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype
                )
            ]
        return []
