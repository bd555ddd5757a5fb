"""Obstacle observations over MAVLink, from a separate system (docs/ARCHITECTURE.md §8).

The simulator's sensors (``World.obstacle_observations(i)``) see obstacles two ways,
and each goes out on vehicle i's API link from system id 200 (configurable):

- surface points with stable ids: one ``OBSTACLE_DISTANCE_3D`` (ardupilotmega dialect)
  per point, from component 196 (MAV_COMP_ID_OBSTACLE_AVOIDANCE), frame
  MAV_FRAME_LOCAL_NED, ``obstacle_id`` = the point's stable id (uint16), x/y/z the point
  in local NED, min/max_distance the sensor's range (0 and ``max_range``);
- rigid bodies: one ``ODOMETRY`` per pose sample, from component
  ``BODY_COMPID_BASE + body index`` (25 + b: MAV_COMP_ID_USER1.., user-defined ids,
  so the component id names the body and no obstacle looks like an autopilot),
  ``frame_id = child_frame_id = MAV_FRAME_LOCAL_NED``: position, attitude quaternion
  (w, x, y, z: body FRD in NED), linear velocity and angular velocity, all in local
  NED. Covariances are unknown (first element NaN).
- range sensors (the simulator's lidar and depth camera, anonymous returns), as a
  real vehicle's sensors or companion computer send them, both in
  MAV_FRAME_BODY_FRD of the vehicle at the scan time:

  * ``OBSTACLE_DISTANCE`` (the horizontal lidar: what PX4 collision prevention and
    ArduPilot proximity consume): 72 sectors, ``increment_f`` = 5°, sector i
    centred on the clockwise angle ``angle_offset`` + 5 i from the nose
    (``angle_offset`` = 0), the smallest range in the sector in cm,
    ``max_distance + 1`` where the sensor sees nothing, UINT16_MAX where it does
    not look; ``min_distance``/``max_distance`` the sensor's range in cm;
    ``time_usec`` the scan time; sensor type LASER;
  * ``OBSTACLE_DISTANCE_3D`` for 3-D clouds (lidar with several beams, depth
    camera): one message per return, ``obstacle_id`` = UINT16_MAX (unknown: the
    returns are anonymous), x/y/z in body FRD (m), min/max_distance in m, and all
    the returns of one scan carry the scan's ``time_boot_ms`` (a batch per scan;
    a receiver puts them in the world frame with the vehicle pose at that time).
    Sensor type LASER (lidar) or INFRARED (depth camera).

- single-beam rangefinders (``--rangefinders``: a ring with MAV_SENSOR_ORIENTATION yaw
  values, a downward PITCH_270): one ``DISTANCE_SENSOR`` per sensor and reading, from
  component 196, as PX4 and ArduPilot take them from a companion: ``time_boot_ms`` the
  reading's time, ``min_distance``/``max_distance``/``current_distance`` in cm (uint16),
  ``current_distance = max_distance + 1`` where nothing is within range, ``type`` LASER,
  ``id`` the sensor's index, ``orientation``, ``covariance`` the range variance in cm²
  (UINT8_MAX when above 254), ``horizontal_fov``/``vertical_fov`` the beam's full angle
  in rad, ``quaternion`` zeros (only CUSTOM needs it), ``signal_quality`` 100 with a
  return, 0 (unknown) without; a lost reading is not sent.

Every component that sends announces itself with a 1 Hz ``HEARTBEAT``
(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID): SDKs and ground stations see
an onboard sensor computer, not a second vehicle.

A receiver says which of these it reads with MAV_CMD_SET_MESSAGE_INTERVAL addressed to
this system (:meth:`ObstaclePublisher.command`): OBSTACLE_DISTANCE_3D (surface points
and 3-D clouds) or ODOMETRY (poses), interval -1 to stop, 0 for the default, > 0 for
points a period (poses keep the sensor's rate). What no one reads is then not built:
a commander flying on poses dropped every point scan (~85 us of the simulator's tick).
The heartbeats stay those of the configured components.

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

from flightvf.frames import enu_to_ned, quat_enu_flu_to_ned_frd, swap_enu_ned_vector
from flightvf.mavlink_records import OD3D_RECORD as _OD3D_DTYPE
from flightvf.mavlink_records import x25_crc_rows
from sim.sensors import N_SECTORS, sector_distances
from sim.sitl.link import UdpLink

log = logging.getLogger(__name__)

OBSTACLE_SYSID = 200
POINTS_COMPID = mavlink.MAV_COMP_ID_OBSTACLE_AVOIDANCE  # 196
BODY_COMPID_BASE = mavlink.MAV_COMP_ID_USER1  # 25: body b sends from 25 + b
MAX_BODIES = mavlink.MAV_COMP_ID_USER75 - mavlink.MAV_COMP_ID_USER1 + 1  # 75
UNKNOWN_ID = 0xFFFF  # obstacle_id of an anonymous return
FRD = np.array([1.0, -1.0, -1.0])  # FLU -> FRD
MAX_DATAGRAM_BYTES = 1400  # stay under a typical MTU
_NAN21 = [math.nan] + [0.0] * 20

# Points are the bulk of the traffic (hundreds per scan), and pymavlink needs ~17 us to
# pack one. Unsigned frames of this one message are packed here instead, a whole scan at
# once (checked byte for byte against pymavlink in the tests); the per-frame packer
# below is the reference the batch is checked against too.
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


# A whole scan at once: every point's frame is a row of one (N, 40) byte array and the
# CRC runs down its columns, two bytes a step through a 64 Ki-entry table (for a
# reflected 16-bit CRC, feeding the word w from state c is T16[c ^ w]: two zero bytes
# from that state). ~1 us a point instead of ~3 through struct and binascii per frame.
assert _OD3D_DTYPE.itemsize == _OD3D_PAYLOAD.size
OD3D_FRAME_LEN = 12 + _OD3D_PAYLOAD.size  # untrimmed: the last payload byte (frame) is not 0


def pack_obstacle_distance_3d_batch(
    seq0: int,
    sysid: int,
    compid: int,
    time_boot_ms: int,
    sensor_type: int,
    frame: int,
    obstacle_ids: np.ndarray,
    xyz: np.ndarray,
    min_distance: float,
    max_distance: float,
) -> bytes:
    """The unsigned MAVLink 2 OBSTACLE_DISTANCE_3D frames of one scan, concatenated, with
    sequence numbers from ``seq0`` on: byte for byte what pymavlink packs one at a time.
    Every frame is :data:`OD3D_FRAME_LEN` bytes; ``frame`` must not be 0 (a zero last
    byte would be trimmed from the payload, and the frames would differ in length)."""
    if frame == 0:
        raise ValueError("frame 0 (MAV_FRAME_GLOBAL) trims the payload; pack it per frame")
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    n = len(xyz)
    pay = np.empty(n, dtype=_OD3D_DTYPE)
    pay["t"] = time_boot_ms
    pay["x"], pay["y"], pay["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    pay["mn"], pay["mx"] = min_distance, max_distance
    pay["id"] = obstacle_ids
    pay["type"], pay["frame"] = sensor_type, frame
    rows = np.empty((n, OD3D_FRAME_LEN), dtype=np.uint8)
    rows[:, 0] = 0xFD
    rows[:, 1:10] = (_OD3D_PAYLOAD.size, 0, 0, 0, sysid, compid,
                     _OD3D_ID & 0xFF, (_OD3D_ID >> 8) & 0xFF, _OD3D_ID >> 16)  # fmt: skip
    rows[:, 4] = (seq0 + np.arange(n)) & 0xFF
    rows[:, 10:38] = pay.view(np.uint8).reshape(n, _OD3D_PAYLOAD.size)
    # The CRC covers header (without the magic), payload and CRC_EXTRA: bytes 1..37 and
    # the extra byte, 38 bytes, put where the CRC goes to keep the rows word aligned.
    rows[:, 38] = _OD3D_CRC_EXTRA[0]
    crc = x25_crc_rows(rows[:, 1:39].copy())
    rows[:, 38] = crc & 0xFF
    rows[:, 39] = crc >> 8
    return rows.tobytes()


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
        sectors: bool = True,
        cloud: bool = True,
        heartbeat_period: float = 1.0,
    ) -> None:
        self.world = world
        self.index = index
        self.link = link
        self.sysid = sysid
        self.point_period = 0.0 if point_rate <= 0 else 1.0 / point_rate
        self._default_point_period = self.point_period
        self.max_range = max_range
        self.points = points
        self.poses = poses
        self._next_points = 0.0
        self.sent_points = 0
        self.sent_poses = 0
        self._warned_ids = False
        self._seq = 0
        self.sectors = sectors
        self.cloud = cloud
        self.sent_sectors = 0
        self.sent_cloud = 0
        self.sent_ranges = 0
        self.heartbeat_period = heartbeat_period
        self._next_hb = 0.0
        self._components: set[int] = set()
        self._held_clouds: list[tuple[object, np.ndarray]] = []  # (scan, body points)
        self._held_points = None  # the newest surface-point scan, until publish_bulk
        # What the receiver asked for (``command``): the messages built and sent.
        self.points_wanted = True  # OBSTACLE_DISTANCE_3D: surface points and 3-D clouds
        self.poses_wanted = True  # ODOMETRY
        self.commands = 0

    def components(self) -> list[int]:
        """The component ids this publisher sends from (each with its heartbeat)."""
        comps = set()
        if self.points or self.cloud or self.world.sensors[self.index].rangefinders:
            comps.add(POINTS_COMPID)
        if self.poses:
            n = min(len(self.world.obstacles), MAX_BODIES)
            comps.update(BODY_COMPID_BASE + b for b in range(n))
        return sorted(comps)

    def command(self, msg) -> int:
        """A COMMAND_LONG addressed to this system: its MAV_RESULT (module doc)."""
        self.commands += 1
        if msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return mavlink.MAV_RESULT_UNSUPPORTED
        msg_id, interval = msg.param1, msg.param2
        if not (math.isfinite(msg_id) and math.isfinite(interval)):
            return mavlink.MAV_RESULT_DENIED
        on = interval >= 0
        if int(msg_id) == _OD3D_ID:
            self.points_wanted = on
            if interval > 0:
                self.point_period = interval * 1e-6
            elif interval == 0:
                self.point_period = self._default_point_period
        elif int(msg_id) == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            self.poses_wanted = on
        else:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED

    def _heartbeats(self, t: float) -> None:
        if t < self._next_hb:
            return
        self._next_hb = t + self.heartbeat_period
        for comp in self.components():
            m = mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
            self.link.send(m, self.sysid, comp)

    def publish(self, t: float, bulk: bool = True) -> None:
        """Send what the sensors observed since the last call. ``bulk=False`` holds the
        point clouds and surface points (hundreds of frames) for :meth:`publish_bulk`:
        a lockstep tick sends them ahead of its bundle (the vehicle state and the few
        messages a commander acts on, in one datagram)."""
        self._heartbeats(t)
        obs = self.world.obstacle_observations(self.index)
        if obs:
            for scan in obs.lidar:
                self._send_scan(scan)
            for scan in obs.depth:
                self._send_scan(scan)
            for reading in obs.ranges:
                self._send_ranges(reading)
            if self.poses and self.poses_wanted:
                for pose in obs.poses:
                    self._send_pose(pose)
            if self.points and self.points_wanted and obs.points and t >= self._next_points:
                # From the due time, not the send: judged at tick times (40 ms ticks, a
                # 100 ms period), t + period sent at 8.3 Hz. A late send (a stall, no
                # scan at the tick) restarts the phase rather than bursting to catch up.
                nxt = self._next_points + self.point_period
                self._next_points = nxt if nxt > t else t + self.point_period
                self._held_points = obs.points[-1]
        if bulk:
            self.publish_bulk()

    def publish_bulk(self, ahead: bool = False) -> None:
        """The clouds and surface points held by ``publish(t, bulk=False)``; ``ahead``:
        sent at once, before the link's open bundle goes out."""
        clouds, self._held_clouds = self._held_clouds, []
        for scan, pb in clouds:
            self._send_cloud(scan, pb, ahead)
        points, self._held_points = self._held_points, None
        if points is not None:
            self._send_points(points, ahead)

    def _send_points(self, scan, ahead: bool = False) -> None:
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
        if not self.link.signing.enabled:
            self._send_batch(ms, sensor, frame, ids[ok], ned, 0.0, self.max_range, ahead)
            self.sent_points += len(ned)
            return
        batch = bytearray()
        dests = self.link.destinations()
        for pid, (x, y, z) in zip(ids[ok].tolist(), ned.tolist()):
            m = mavlink.MAVLink_obstacle_distance_3d_message(
                ms, sensor, frame, pid, x, y, z, 0.0, self.max_range
            )
            buf = self.link.pack(m, self.sysid, POINTS_COMPID)
            if len(batch) + len(buf) > MAX_DATAGRAM_BYTES:
                self._flush(batch, dests, ahead)
                batch = bytearray()
            batch += buf
            self.sent_points += 1
        self._flush(batch, dests, ahead)

    def _send_batch(
        self, ms, sensor, frame, ids, xyz, min_distance, max_distance, ahead: bool = False
    ) -> None:
        """Unsigned frames of one scan, packed at once, as many to a datagram as fit."""
        data = pack_obstacle_distance_3d_batch(
            self._seq, self.sysid, POINTS_COMPID, ms, sensor, frame, ids, xyz,
            min_distance, max_distance,
        )  # fmt: skip
        self._seq += len(xyz)
        step = (MAX_DATAGRAM_BYTES // OD3D_FRAME_LEN) * OD3D_FRAME_LEN
        dests = self.link.destinations()
        for k in range(0, len(data), step):
            self._flush(data[k : k + step], dests, ahead)

    def _send_scan(self, scan) -> None:
        """A lidar or depth scan: OBSTACLE_DISTANCE (horizontal lidar) and/or anonymous
        OBSTACLE_DISTANCE_3D returns in body FRD, stamped with the scan time."""
        pb = np.asarray(scan.points_body, dtype=float).reshape(-1, 3)
        horizontal = scan.kind == "lidar" and (len(pb) == 0 or np.all(np.abs(pb[:, 2]) < 1e-9))
        if self.sectors and horizontal:
            self._send_sectors(scan, pb)
        if self.cloud and self.points_wanted and not horizontal and len(pb):
            self._held_clouds.append((scan, pb))

    def _send_sectors(self, scan, pb: np.ndarray) -> None:
        d = sector_distances(pb, scan.max_range)
        max_cm = min(int(round(scan.max_range * 100)), 0xFFFE - 1)
        m = mavlink.MAVLink_obstacle_distance_message(
            int(round(scan.t * 1e6)),
            mavlink.MAV_DISTANCE_SENSOR_LASER,
            d.tolist(),
            5,
            1,
            max_cm,
            360.0 / N_SECTORS,
            0.0,
            mavlink.MAV_FRAME_BODY_FRD,
        )
        self.link.send(m, self.sysid, POINTS_COMPID)
        self.sent_sectors += 1

    def _send_cloud(self, scan, pb: np.ndarray, ahead: bool = False) -> None:
        if len(pb) == 0:
            return
        frd = pb * FRD
        ms = int(round(scan.t * 1000.0)) & 0xFFFFFFFF
        sensor = (
            mavlink.MAV_DISTANCE_SENSOR_LASER
            if scan.kind == "lidar"
            else mavlink.MAV_DISTANCE_SENSOR_INFRARED
        )
        frame = mavlink.MAV_FRAME_BODY_FRD
        rmax = float(scan.max_range)
        if not self.link.signing.enabled:
            ids = np.full(len(frd), UNKNOWN_ID)
            self._send_batch(ms, sensor, frame, ids, frd, 0.0, rmax, ahead)
            self.sent_cloud += len(frd)
            return
        batch = bytearray()
        dests = self.link.destinations()
        for x, y, z in frd.tolist():
            m = mavlink.MAVLink_obstacle_distance_3d_message(
                ms, sensor, frame, UNKNOWN_ID, x, y, z, 0.0, rmax
            )
            buf = self.link.pack(m, self.sysid, POINTS_COMPID)
            if len(batch) + len(buf) > MAX_DATAGRAM_BYTES:
                self._flush(batch, dests, ahead)
                batch = bytearray()
            batch += buf
            self.sent_cloud += 1
        self._flush(batch, dests, ahead)

    def _send_ranges(self, reading) -> None:
        """Every rangefinder's reading as DISTANCE_SENSOR (module doc for the fields)."""
        for m in distance_sensor_messages(reading):
            self.link.send(m, self.sysid, POINTS_COMPID)
            self.sent_ranges += 1

    def _flush(self, batch: bytearray, dests, ahead: bool) -> None:
        """``ahead``: at once, before the link's open bundle (else into it)."""
        if batch:
            send = self.link.send_now if ahead else self.link.send_raw
            for addr in dests:
                send(bytes(batch), addr)

    def _send_pose(self, pose) -> None:
        qx, qy, qz, qw = (float(c) for c in pose.quat_xyzw)
        q = quat_enu_flu_to_ned_frd(np.array([qw, qx, qy, qz]))
        # swap_enu_ned_vector: enu_to_ned's numbers for a finite 3-vector, without three small
        # matrix products per pose (two poses a lockstep tick at 50 Hz)
        p = swap_enu_ned_vector(pose.position)
        v = swap_enu_ned_vector(pose.velocity)
        w = swap_enu_ned_vector(pose.angular_velocity)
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
        if int(pose.body_index) >= MAX_BODIES:
            return
        compid = BODY_COMPID_BASE + int(pose.body_index)
        self.link.send(m, self.sysid, compid)
        self.sent_poses += 1


def distance_sensor_messages(reading) -> list:
    """One ``DISTANCE_SENSOR`` per reported rangefinder of a ``sim.sensors.RangeReading``
    (lost readings are not sent): the fields as PX4 and ArduPilot read them (module doc)."""
    min_cm = int(round(reading.min_range * 100.0))
    max_cm = int(round(reading.max_range * 100.0))
    var = (reading.std * 100.0) ** 2
    covariance = int(round(var)) if var <= 254.0 else 0xFF
    fov = math.radians(reading.fov_deg)
    ms = int(round(reading.t * 1000.0)) & 0xFFFFFFFF
    out = []
    for i, (orient, d, ok) in enumerate(
        zip(reading.orientations, reading.distances, reading.valid)
    ):
        if not ok:
            continue
        if math.isfinite(d) and d <= reading.max_range:
            # noise may carry a reading past either limit: report what the sensor can
            cm = min(max(int(round(d * 100.0)), min_cm), max_cm - 1)
            quality = 100
        else:
            cm, quality = max_cm + 1, 0
        out.append(
            mavlink.MAVLink_distance_sensor_message(
                ms,
                min_cm,
                max_cm,
                cm,
                mavlink.MAV_DISTANCE_SENSOR_LASER,
                i,
                int(orient),
                covariance,
                fov,
                fov,
                [0.0, 0.0, 0.0, 0.0],
                quality,
            )  # fmt: skip
        )
    return out
