"""Flying AUTO.MISSION: the current item becomes a position target, as PX4's navigator.

Per item (``sim.sitl.mission`` holds the list and the current index):

- NAV_TAKEOFF: climb to the item's altitude (above home for relative frames); on the
  ground any mission starts with such a climb to the first item's altitude
  (at least MIS_TAKEOFF_ALT), as PX4 takes off before a mission.
- NAV_WAYPOINT: fly to lat/lon/alt; reached within the acceptance radius (param2, or
  NAV_ACC_RAD) and 0.3 m vertically, then wait param1 seconds (hold time).
- NAV_LOITER_TIME / NAV_DELAY: hold param1 seconds; NAV_LOITER_UNLIM: hold for ever.
- NAV_LAND: fly over the point (if it has one), land; the mission ends on the ground
  and the usual auto-disarm follows. NAV_RETURN_TO_LAUNCH: switch to AUTO.RTL, as
  PX4's MissionBlock issues the RTL command.
- DO_* items (speed, camera, gimbal, jump) are passed over.

Each reached item is announced with MISSION_ITEM_REACHED; MISSION_CURRENT (1 Hz and
on every change) carries the current item, the total and the mission state. After
the last item the vehicle holds (AUTO.LOITER), as PX4 does.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import ned_to_enu
from sim.sitl import px4_modes as px4
from sim.sitl.endpoint_core import ACCEPTED, DENIED
from sim.sitl.mission import NAV_COMMANDS, MissionItem, item_error

VERTICAL_ACCEPT_M = 0.3
MISSION_STATE_NO_MISSION = 1
MISSION_STATE_NOT_STARTED = 2
MISSION_STATE_ACTIVE = 3
MISSION_STATE_COMPLETE = 5


class MissionFlight:
    """Executes the stored mission in AUTO.MISSION."""

    mission_phase: str | None = None  # "takeoff" | "goto" | "hold" | "land" | None
    mission_hold_until: float = 0.0
    mission_done: bool = False
    mission_started: bool = False
    _mission_version: int = -1

    # ------------------------------------------------------------- queries

    def _items(self) -> list[MissionItem]:
        return self.mission.store.mission

    def mission_flyable(self) -> bool:
        items = self._items()
        return any(it.command in NAV_COMMANDS for it in items) and all(
            item_error(it) is None for it in items
        )

    def mission_current_message(self):
        items = self._items()
        if not items:
            return mavlink.MAVLink_mission_current_message(0, 0, MISSION_STATE_NO_MISSION, 0)
        if self.mission_done:
            state = MISSION_STATE_COMPLETE
        elif self.mission_started:
            state = MISSION_STATE_ACTIVE
        else:
            state = MISSION_STATE_NOT_STARTED
        mode = 1 if self.mode == px4.AUTO_MISSION else 2
        seq = min(self.mission.store.current, len(items) - 1)
        return mavlink.MAVLink_mission_current_message(seq, len(items), state, mode)

    def _target(self, item: MissionItem, s) -> np.ndarray:
        """The item's point in world ENU (its own lat/lon, or here when it has none)."""
        if item.frame in (
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ):
            alt = self.home.alt + self.home_enu[2] + item.z
        elif item.frame == mavlink.MAV_FRAME_MISSION or not math.isfinite(item.z):
            alt = self.home.alt + float(s.pos[2])
        else:
            alt = item.z
        if item.has_position:
            p = ned_to_enu(self.home.local(item.lat, item.lon, alt))
        else:
            p = np.array([s.pos[0], s.pos[1], alt - self.home.alt])
        p[2] = max(p[2], self.ground_z + 0.2)
        return p

    # ----------------------------------------------------------- requests

    def mission_start_request(self, first: float) -> int:
        """MAV_CMD_MISSION_START: AUTO.MISSION from item ``first`` (as PX4)."""
        if math.isfinite(first) and 0 <= first < len(self._items()) and first == int(first):
            self.mission.set_current(int(first))
        if not self.mission_flyable():
            return DENIED
        return self.set_mode_request(
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_AUTO, px4.SUB_AUTO_MISSION
        )

    def mission_set_current_request(self, seq: float) -> int:
        if not (math.isfinite(seq) and 0 <= seq < len(self._items()) and seq == int(seq)):
            return DENIED
        self.mission.set_current(int(seq))
        return ACCEPTED

    # ------------------------------------------------------------- flight

    def mission_begin(self) -> None:
        """Entering AUTO.MISSION armed (or arming in it): fly the current item."""
        self.mission_done = False
        self.mission_started = True
        self._mission_version = self.mission.store.version
        items = self._items()
        if not items:
            return
        if self.mission.store.current >= len(items):
            self.mission.set_current(0)
            self._mission_version = self.mission.store.version
        s = self.vehicle.estimated_state()
        if self.landed:
            item = items[self.mission.store.current]
            climb = max(self.param("MIS_TAKEOFF_ALT"), self._target(item, s)[2] - self.ground_z)
            if item.command in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
                climb = self.param("MIS_TAKEOFF_ALT")
            self.mission_phase = "takeoff"
            self.takeoff_z = None
            self.vehicle.takeoff(climb)
            self._mission_takeoff_z = self.ground_z + climb
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Mission: takeoff")
            return
        self._mission_item_start(s)

    def _mission_item_start(self, s) -> None:
        items = self._items()
        seq = self.mission.store.current
        while seq < len(items) and items[seq].command not in NAV_COMMANDS:
            self._item_reached(seq)  # DO_* items are passed over
            seq += 1
            self.mission.store.current = min(seq, len(items) - 1)
        if seq >= len(items):
            self._mission_finished()
            return
        item = items[seq]
        cmd = item.command
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._item_reached(seq)
            self.mission_done = True
            self._enter(px4.AUTO_RTL)
            return
        if cmd in (
            mavlink.MAV_CMD_NAV_LOITER_UNLIM,
            mavlink.MAV_CMD_NAV_LOITER_TIME,
            mavlink.MAV_CMD_NAV_DELAY,
        ):
            if item.has_position:
                self.vehicle.set_position_setpoint(self._target(item, s))
            else:
                self.vehicle.hold()
            self.mission_phase = "hold"
            forever = cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM
            hold = item.params[0] if math.isfinite(item.params[0]) else 0.0
            self.mission_hold_until = math.inf if forever else self.t + max(0.0, hold)
            return
        target = self._target(item, s)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if not item.has_position:
                self.mission_phase = "land"
                self.vehicle.land()
                return
            target[2] = s.pos[2]
        self.vehicle.set_position_setpoint(target)
        self.mission_phase = "goto"
        self._mission_goal = target

    def _item_reached(self, seq: int) -> None:
        self.broadcast(mavlink.MAVLink_mission_item_reached_message(seq))

    def _advance(self, s) -> None:
        items = self._items()
        seq = self.mission.store.current
        self._item_reached(seq)
        if seq + 1 >= len(items):
            self._mission_finished()
            return
        self.mission.store.current = seq + 1
        self.broadcast(self.mission_current_message())
        self._mission_item_start(s)

    def _mission_finished(self) -> None:
        self.mission_done = True
        self.mission_phase = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, "Mission finished, loitering")
        self.broadcast(self.mission_current_message())
        self.mode = px4.AUTO_LOITER
        if not self.landed:
            self.vehicle.hold()

    def _acceptance(self, item: MissionItem) -> float:
        r = item.params[1]
        return r if math.isfinite(r) and r > 0.0 else self.param("NAV_ACC_RAD")

    def mission_step(self, t: float, s) -> None:
        """Per physics step in AUTO.MISSION, armed."""
        if self.mission.store.version != self._mission_version:
            # A new upload or MISSION_SET_CURRENT: fly from the (new) current item.
            self._mission_version = self.mission.store.version
            if not self.landed:
                self.mission_done = False
                self._mission_item_start(s)
            return
        items = self._items()
        if not items or self.mission_done:
            return
        item = items[min(self.mission.store.current, len(items) - 1)]
        phase = self.mission_phase
        if phase == "takeoff":
            if s.pos[2] >= self._mission_takeoff_z - 0.1:
                if item.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                    self._advance(s)
                else:
                    self._mission_item_start(s)
        elif phase == "goto":
            goal = self._mission_goal
            horiz = math.hypot(s.pos[0] - goal[0], s.pos[1] - goal[1])
            if horiz <= self._acceptance(item) and abs(s.pos[2] - goal[2]) <= VERTICAL_ACCEPT_M:
                if item.command == mavlink.MAV_CMD_NAV_LAND:
                    self.mission_phase = "land"
                    self.vehicle.land()
                    return
                hold = item.params[0]
                if (
                    item.command == mavlink.MAV_CMD_NAV_WAYPOINT
                    and math.isfinite(hold)
                    and hold > 0
                ):
                    self.mission_phase = "hold"
                    self.mission_hold_until = t + hold
                    return
                self._advance(s)
        elif phase == "hold":
            if t >= self.mission_hold_until:
                self._advance(s)
        elif phase == "land" and self.landed:
            self._item_reached(self.mission.store.current)
            self.mission_done = True
            self.mission_phase = None
