"""The MAVLink mission protocol as PX4 speaks it (``mavlink_mission.cpp``).

One store per mission type (mission, fence, rally). Transfers, with the sender as the
one transfer partner:

- **download**: MISSION_REQUEST_LIST -> MISSION_COUNT; each MISSION_REQUEST_INT (or
  MISSION_REQUEST) -> MISSION_ITEM_INT (or MISSION_ITEM); the partner's MISSION_ACK
  ends it. A request for the item just sent again is answered again; any other
  sequence aborts with MAV_MISSION_ERROR. An empty list is COUNT 0 and ends at once.
- **upload**: MISSION_COUNT -> MISSION_REQUEST_INT 0, each MISSION_ITEM_INT -> the next
  request, the last -> MISSION_ACK ACCEPTED and the new list replaces the old one. An
  item that cannot be flown (unknown command, unsupported frame, non-finite position)
  aborts with its error (MAV_MISSION_UNSUPPORTED, _UNSUPPORTED_FRAME, _INVALID_PARAM*)
  and the old list stays: a partial upload never becomes the mission. Count 0 clears;
  more than ``capacity`` items: MAV_MISSION_NO_SPACE.
- **timeouts**: during an upload the request is repeated every ``RETRY_S`` without
  an answer; a transfer with no traffic for ``TIMEOUT_S`` is abandoned ("Operation
  timeout"), as PX4's 250 ms / 5 s. These are wall seconds: they are about the link,
  and simulated time may stand still in lockstep.
- MISSION_CLEAR_ALL -> ACK ACCEPTED; MISSION_SET_CURRENT changes the current item.

Replies are addressed to the sender (target_system/component). Flying the mission
is ``sim.sitl.mission_flight``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

RETRY_S = 0.25  # MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
TIMEOUT_S = 5.0  # MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
CAPACITY = 500

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
TYPES = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)

# Navigation commands this vehicle flies, and commands it accepts and passes over
# (speed, camera, gimbal: nothing to act on here, as a PX4 without that hardware).
NAV_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_DELAY,
}
PASSIVE_COMMANDS = {
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_DO_MOUNT_CONTROL,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    mavlink.MAV_CMD_DO_DIGICAM_CONTROL,
    mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE,
    mavlink.MAV_CMD_VIDEO_START_CAPTURE,
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    mavlink.MAV_CMD_SET_CAMERA_MODE,
    mavlink.MAV_CMD_SET_CAMERA_ZOOM,
    mavlink.MAV_CMD_SET_CAMERA_FOCUS,
    mavlink.MAV_CMD_DO_VTOL_TRANSITION,
    mavlink.MAV_CMD_DO_JUMP,
}
GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
RELATIVE_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
FENCE_RALLY_COMMANDS = {
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    mavlink.MAV_CMD_NAV_RALLY_POINT,
}


@dataclass(frozen=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it (x, y in degE7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    @property
    def has_position(self) -> bool:
        return self.frame in GLOBAL_FRAMES and not (self.x == 0 and self.y == 0)


def item_error(item: MissionItem) -> int | None:
    """The MAV_MISSION_RESULT that refuses ``item``, or None when it can be flown."""
    if item.mission_type != MISSION:
        if item.command not in FENCE_RALLY_COMMANDS:
            return mavlink.MAV_MISSION_UNSUPPORTED
        return None
    if item.command not in NAV_COMMANDS | PASSIVE_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_COMMANDS and item.command != mavlink.MAV_CMD_NAV_DELAY:
        if item.frame not in GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if item.frame in GLOBAL_FRAMES:
            if not (-90e7 <= item.x <= 90e7):
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not (-180e7 <= item.y <= 180e7):
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
            if not math.isfinite(item.z) or abs(item.z) > 10_000.0:
                return mavlink.MAV_MISSION_INVALID_PARAM7
    for k, p in enumerate(item.params[:2]):
        if math.isinf(p):
            return mavlink.MAV_MISSION_INVALID_PARAM1 + k
    return None


def _from_msg(msg) -> MissionItem:
    if msg.get_type() == "MISSION_ITEM":  # float lat/lon in degrees
        x, y = msg.x, msg.y
        if not (math.isfinite(x) and math.isfinite(y)):
            x = y = 1e12  # refused by item_error as out of range
        x, y = int(round(x * 1e7)), int(round(y * 1e7))
    else:
        x, y = int(msg.x), int(msg.y)
    return MissionItem(
        msg.seq,
        msg.frame,
        msg.command,
        msg.current,
        msg.autocontinue,
        (msg.param1, msg.param2, msg.param3, msg.param4),
        x,
        y,
        float(msg.z),
        getattr(msg, "mission_type", MISSION),
    )


def _item_message(item: MissionItem, sysid: int, compid: int, as_int: bool, current: int):
    args = (
        sysid,
        compid,
        item.seq,
        item.frame,
        item.command,
        1 if item.seq == current else 0,
        item.autocontinue,
        *item.params,
    )
    if as_int:
        return mavlink.MAVLink_mission_item_int_message(
            *args, item.x, item.y, item.z, item.mission_type
        )
    return mavlink.MAVLink_mission_item_message(
        *args, item.x / 1e7, item.y / 1e7, item.z, item.mission_type
    )


@dataclass
class MissionStore:
    """The lists the vehicle holds; ``current`` is the mission's active item."""

    lists: dict[int, list[MissionItem]] = field(default_factory=lambda: {t: [] for t in TYPES})
    current: int = 0
    version: int = 0  # bumped on every change, so the flight knows to restart

    @property
    def mission(self) -> list[MissionItem]:
        return self.lists[MISSION]

    def replace(self, mtype: int, items: list[MissionItem]) -> None:
        self.lists[mtype] = items
        if mtype == MISSION:
            self.current = 0
            for it in items:
                if it.current:
                    self.current = it.seq
            self.version += 1


@dataclass
class _Transfer:
    kind: str  # "upload" | "download"
    partner: tuple[int, int]
    addr: object
    mtype: int
    count: int
    seq: int = 0
    items: list = field(default_factory=list)
    last_recv: float = 0.0
    last_sent: float = 0.0
    as_int: bool = True


class MissionResponder:
    """Mission micro-service of one vehicle. ``handle`` returns the replies to send to
    the sender; ``poll`` returns (message, address) pairs for retries."""

    def __init__(self, store: MissionStore | None = None, capacity: int = CAPACITY) -> None:
        self.store = store or MissionStore()
        self.capacity = capacity
        self.transfer: _Transfer | None = None
        self.notices: list[tuple[int, str]] = []  # (severity, text) for STATUSTEXT
        self.stats = {"uploads": 0, "downloads": 0, "aborted": 0, "timeouts": 0, "retries": 0}

    def _ack(self, partner, result: int, mtype: int):
        return mavlink.MAVLink_mission_ack_message(partner[0], partner[1], result, mtype)

    def _abort(self, result: int, why: str) -> list:
        tr = self.transfer
        self.transfer = None
        self.stats["aborted"] += 1
        self.notices.append((mavlink.MAV_SEVERITY_CRITICAL, why))
        return [self._ack(tr.partner, result, tr.mtype)]

    def _request(self, tr: _Transfer, now: float):
        tr.last_sent = now
        return mavlink.MAVLink_mission_request_int_message(
            tr.partner[0], tr.partner[1], tr.seq, tr.mtype
        )

    def handle(self, msg, now: float | None = None, addr=None) -> list:
        now = time.monotonic() if now is None else now
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", MISSION)
        tr = self.transfer
        if tr is not None and now - tr.last_recv > TIMEOUT_S:
            tr = self.transfer = None
        if kind == "MISSION_REQUEST_LIST":
            if mtype not in TYPES:
                return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
            if tr is not None and tr.partner != partner:
                self.notices.append((mavlink.MAV_SEVERITY_INFO, "Mission download ignored, busy"))
                return []
            items = self.store.lists[mtype]
            self.transfer = None
            if items:
                self.transfer = _Transfer(
                    "download", partner, addr, mtype, len(items), last_recv=now
                )
            self.stats["downloads"] += 1
            return [
                mavlink.MAVLink_mission_count_message(partner[0], partner[1], len(items), mtype)
            ]
        if kind == "MISSION_COUNT":
            if mtype not in TYPES:
                return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
            if tr is not None and tr.partner != partner:
                return [self._ack(partner, mavlink.MAV_MISSION_ERROR, mtype)]
            self.transfer = None
            if msg.count > self.capacity:
                return [self._ack(partner, mavlink.MAV_MISSION_NO_SPACE, mtype)]
            if msg.count == 0:
                self.store.replace(mtype, [])
                return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mtype)]
            tr = self.transfer = _Transfer("upload", partner, addr, mtype, msg.count, last_recv=now)
            return [self._request(tr, now)]
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if tr is None or tr.kind != "upload" or tr.partner != partner or mtype != tr.mtype:
                return []  # PX4 ignores items outside a transfer
            tr.last_recv = now
            if msg.seq < tr.seq:
                return []  # a duplicate of an item already stored
            if msg.seq > tr.seq:
                return self._abort(
                    mavlink.MAV_MISSION_INVALID_SEQUENCE, "Mission upload: bad sequence"
                )
            item = _from_msg(msg)
            err = item_error(item)
            if err is not None:
                return self._abort(err, f"Mission item {item.seq} refused (cmd {item.command})")
            tr.items.append(item)
            tr.seq += 1
            if tr.seq < tr.count:
                return [self._request(tr, now)]
            self.transfer = None
            self.store.replace(tr.mtype, tr.items)
            self.stats["uploads"] += 1
            return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, tr.mtype)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.store.lists.get(mtype, [])
            if tr is None or tr.kind != "download" or tr.partner != partner:
                if tr is None and not items:
                    # No item exists at any index (an empty list ends at COUNT 0).
                    return [self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)]
                return []  # PX4 silently ignores requests outside a transfer
            if mtype != tr.mtype:
                return []
            tr.last_recv = now
            if msg.seq == tr.seq and tr.seq < tr.count:
                tr.seq += 1
            elif msg.seq != tr.seq - 1:
                return self._abort(mavlink.MAV_MISSION_ERROR, "Mission download: unexpected item")
            if msg.seq >= len(items):
                return self._abort(mavlink.MAV_MISSION_ERROR, "Mission download: unexpected item")
            as_int = kind == "MISSION_REQUEST_INT"
            return [_item_message(items[msg.seq], *partner, as_int, self.store.current)]
        if kind == "MISSION_ACK":
            if tr is not None and tr.partner == partner:
                if tr.kind == "download" or msg.type == mavlink.MAV_MISSION_OPERATION_CANCELLED:
                    self.transfer = None
            return []
        if kind == "MISSION_CLEAR_ALL":
            if mtype == mavlink.MAV_MISSION_TYPE_ALL:
                for t in TYPES:
                    self.store.replace(t, [])
            elif mtype in TYPES:
                self.store.replace(mtype, [])
            else:
                return [self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mtype)]
            return [self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mtype)]
        if kind == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < len(self.store.mission):
                self.set_current(msg.seq)
            else:
                self.notices.append((mavlink.MAV_SEVERITY_CRITICAL, "WP CURR CMD: not in list"))
            return []
        return []

    def set_current(self, seq: int) -> None:
        self.store.current = seq
        self.store.version += 1

    def poll(self, now: float | None = None) -> list:
        """Retries and timeouts: (message, address) pairs to send now."""
        now = time.monotonic() if now is None else now
        tr = self.transfer
        if tr is None:
            return []
        if now - tr.last_recv > TIMEOUT_S:
            self.transfer = None
            if tr.kind == "download" and tr.seq >= tr.count:
                return []  # every item was sent; only the client's final ACK is missing
            self.stats["timeouts"] += 1
            self.notices.append((mavlink.MAV_SEVERITY_CRITICAL, "Operation timeout"))
            return []
        if tr.kind == "upload" and now - tr.last_sent > RETRY_S:
            self.stats["retries"] += 1
            return [(self._request(tr, now), tr.addr)]
        return []


def reseq(items: list[MissionItem]) -> list[MissionItem]:
    """Items numbered 0..n-1 (for building missions in code)."""
    return [replace(it, seq=i) for i, it in enumerate(items)]
