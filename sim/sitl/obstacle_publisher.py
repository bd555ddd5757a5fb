"""Obstacle observations over MAVLink, from a separate system (docs/ARCHITECTURE.md §8).

The simulator's sensors (``World.obstacle_observations(i)``) see obstacles two ways,
and each goes out on vehicle i's API link from system id 200 (configurable):

- surface points with stable ids: one ``OBSTACLE_DISTANCE_3D`` (ardupilotmega dialect)
  per point, from component 196 (MAV_COMP_ID_OBSTACLE_AVOIDANCE), frame
  MAV_FRAME_LOCAL_NED, ``obstacle_id`` = the point's stable id (uint16), x/y/z the point
  in local NED, min/max_distance the sensor's range (0 and ``max_range``);
- rigid bodies: one ``ODOMETRY`` per pose sample, from component ``1 + body index`` (the
  component id names the body), ``frame_id = child_frame_id = MAV_FRAME_LOCAL_NED``:
  position, attitude quaternion (w, x, y, z: body FRD in NED), linear velocity and
  angular velocity, all in local NED. Covariances are unknown (first element NaN).

Every OBSTACLE_DISTANCE_3D of one scan carries the scan's time_boot_ms, so a receiver
can regroup a scan. Frames of one scan are packed several to a datagram (MAVLink over
UDP allows this; pymavlink's parser reads them all). Points are published at most at
``point_rate`` Hz of simulated time (the newest scan), poses at the sensor's rate.
"""

from __future__ import annotations

import binascii
import logging
import math
import struct

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.frames import enu_to_ned, quat_enu_flu_to_ned_frd
from sim.sitl.link import UdpLink

log = logging.getLogger(__name__)

OBSTACLE_SYSID = 200
POINTS_COMPID = mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE  # 196
MAX_DATAGRAM_BYTES = 1400  # stay under a typical MTU
_NAN21 = [math.nan] + [0.0] * 20

# Points are the bulk of the traffic (hundreds per scan), and pymavlink needs ~17 us to
# pack one. Unsigned frames of this one message are packed here with struct and the C
# CRC of binascii instead (checked byte for byte against pymavlink in the tests).
_OD3D_ID = mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D
_OD3D_CRC_EXTRA = bytes([mavlink.MAVLink_obstacle_distance_3d_message.crc_extra])
_OD3D_PAYLOAD = struct.Struct("<IfffffHBB")  # wire order
_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))
_REV16 = [int(f"{c:016b}"[::-1], 2) for c in range(1 << 16)]


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX (reflected CCITT, init 0xFFFF) through binascii's CRC-CCITT."""
    return _REV16[binascii.crc_hqx(data.translate(_REV8), 0xFFFF)]


def pack_obstacle_distance_3d(
    seq: int,
    sysid: int,
    compid: int,
    time_boot_ms: int,
    sensor_type: int,
    frame: int,
    obstacle_id: int,
    x: float,
    y: float,
    z: float,
    min_distance: float,
    max_distance: float,
) -> bytes:
    """One unsigned MAVLink 2 OBSTACLE_DISTANCE_3D frame, as pymavlink would pack it."""
    payload = _OD3D_PAYLOAD.pack(
        time_boot_ms, x, y, z, min_distance, max_distance, obstacle_id, sensor_type, frame
    )
    payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 trims trailing zeros
    header = bytes(
        (
            len(payload),
            0,
            0,
            seq & 0xFF,
            sysid,
            compid,
            _OD3D_ID & 0xFF,
            (_OD3D_ID >> 8) & 0xFF,
            _OD3D_ID >> 16,
        )
    )
    crc = x25_crc(header + payload + _OD3D_CRC_EXTRA)
    return b"\xfd" + header + payload + bytes((crc & 0xFF, crc >> 8))


class ObstaclePublisher:
    """Publishes one vehicle's obstacle observations on one link."""

    def __init__(
        self,
        world,
        index: int,
        link: UdpLink,
        *,
        sysid: int = OBSTACLE_SYSID,
        point_rate: float = 10.0,
        max_range: float = 100.0,
        points: bool = True,
        poses: bool = True,
    ) -> None:
        self.world = world
        self.index = index
        self.link = link
        self.sysid = sysid
        self.point_period = 0.0 if point_rate <= 0 else 1.0 / point_rate
        self.max_range = max_range
        self.points = points
        self.poses = poses
        self._next_points = 0.0
        self.sent_points = 0
        self.sent_poses = 0
        self._warned_ids = False
        self._seq = 0

    def publish(self, t: float) -> None:
        obs = self.world.obstacle_observations(self.index)
        if not obs:
            return
        if self.poses:
            for pose in obs.poses:
                self._send_pose(pose)
        if self.points and obs.points and t >= self._next_points:
            self._next_points = t + self.point_period
            self._send_points(obs.points[-1])

    def _send_points(self, scan) -> None:
        ids = np.asarray(scan.ids, dtype=np.int64)
        if len(ids) == 0:
            return
        ok = (ids >= 0) & (ids <= 0xFFFF)
        if not np.all(ok) and not self._warned_ids:
            self._warned_ids = True
            log.warning("obstacle point ids above 65535 cannot be sent and are dropped")
        ned = enu_to_ned(np.asarray(scan.positions, dtype=float)[ok])
        ms = int(scan.t * 1000.0) & 0xFFFFFFFF
        sensor = mavlink.MAV_DISTANCE_SENSOR_UNKNOWN
        frame = mavlink.MAV_FRAME_LOCAL_NED
        batch = bytearray()
        dests = self.link.destinations()
        fast = not self.link.signing.enabled
        for pid, (x, y, z) in zip(ids[ok].tolist(), ned.tolist()):
            if fast:
                buf = pack_obstacle_distance_3d(
                    self._seq,
                    self.sysid,
                    POINTS_COMPID,
                    ms,
                    sensor,
                    frame,
                    pid,
                    x,
                    y,
                    z,
                    0.0,
                    self.max_range,
                )
                self._seq += 1
            else:
                m = mavlink.MAVLink_obstacle_distance_3d_message(
                    ms, sensor, frame, pid, x, y, z, 0.0, self.max_range
                )
                buf = self.link.pack(m, self.sysid, POINTS_COMPID)
            if len(batch) + len(buf) > MAX_DATAGRAM_BYTES:
                self._flush(batch, dests)
                batch = bytearray()
            batch += buf
            self.sent_points += 1
        self._flush(batch, dests)

    def _flush(self, batch: bytearray, dests) -> None:
        if batch:
            for addr in dests:
                self.link.send_raw(bytes(batch), addr)

    def _send_pose(self, pose) -> None:
        qx, qy, qz, qw = (float(c) for c in pose.quat_xyzw)
        q = quat_enu_flu_to_ned_frd(np.array([qw, qx, qy, qz]))
        p = enu_to_ned(pose.position)
        v = enu_to_ned(pose.velocity)
        w = enu_to_ned(pose.angular_velocity)
        frame = mavlink.MAV_FRAME_LOCAL_NED
        m = mavlink.MAVLink_odometry_message(
            int(pose.t * 1e6),
            frame,
            frame,
            float(p[0]),
            float(p[1]),
            float(p[2]),
            [float(c) for c in q],
            float(v[0]),
            float(v[1]),
            float(v[2]),
            float(w[0]),
            float(w[1]),
            float(w[2]),
            _NAN21,
            _NAN21,
            0,
            mavlink.MAV_ESTIMATOR_TYPE_MOCAP,
            100,
        )
        compid = 1 + int(pose.body_index)
        if compid > 255:
            return
        self.link.send(m, self.sysid, compid)
        self.sent_poses += 1
