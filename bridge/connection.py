"""One MAVLink link to one vehicle: connect, heartbeat, flavour, signing, .tlog, the vehicle clock.

pymavlink does the wire format (ardupilotmega dialect, MAVLink 2). This module adds
what a commander needs around it: waiting for the autopilot's heartbeat (not a
GCS's, not the obstacle component's), telling PX4 from ArduPilot, MAVLink 2
signing from a passphrase or a hex key, a telemetry log of both directions that
pymavlink's tools read, and :class:`VehicleClock` -- the vehicle's time
extrapolated between messages, so that a simulator running faster than real
time is flown on its own clock.
"""

from __future__ import annotations

import binascii
import collections
import hashlib
import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set before the import)

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink

# Our own identity on the link: an onboard computer (MAVSDK uses a similar pair).
COMMANDER_SYSTEM_ID = 245
COMMANDER_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

PX4 = "px4"
ARDUPILOT = "ardupilot"
FLAVOURS = (PX4, ARDUPILOT)


class LinkError(RuntimeError):
    """The link could not be opened, or the vehicle did not answer in time."""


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


def signing_key(text: str) -> bytes:
    """A 32-byte MAVLink 2 signing key: 64 hex digits taken as is, anything else hashed.

    SHA-256 of a passphrase is the convention of MAVProxy's ``signing setup``,
    so a key set up there with the same passphrase matches.
    """
    s = text.strip()
    if len(s) == 64:
        try:
            return bytes.fromhex(s)
        except ValueError:
            pass
    if not s:
        raise ValueError("--signing-key: empty key")
    return hashlib.sha256(s.encode("utf-8")).digest()


class TlogWriter:
    """A .tlog: each message as an 8-byte big-endian wall-clock microsecond stamp + its bytes.

    This is the format of ``mavutil.setup_logfile`` (read back by
    ``mavutil.mavlink_connection(path)``, mavlogdump, ground stations); we write
    both directions because pymavlink's UDP reader logs neither.
    """

    def __init__(self, path: str) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 (closed by close())

    def write(self, msgbuf: bytes | bytearray) -> None:
        if self._f is None:
            return
        usec = int(time.time() * 1.0e6) & ~3
        self._f.write(struct.pack(">Q", usec) + bytes(msgbuf))

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class VehicleClock:
    """The vehicle's time (seconds since its boot) extrapolated between timestamped messages.

    The rate of vehicle time per wall second is estimated over a sliding window,
    so a simulator at N x real time is followed; a backward jump (reboot,
    simulator restart) resets the estimate.

    :meth:`now` never runs backwards: a lockstep simulator waits for our setpoints,
    so the extrapolation overshoots the next timestamp it sends; the clock then stays
    at the value it already gave out until the vehicle's time catches up (only a
    restart of the vehicle clock, > 1 s back, moves it back).
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self._samples: collections.deque[tuple[float, float]] = collections.deque()
        self._window = window_s
        self.rate = 1.0
        self.t_last: float | None = None
        self.wall_last: float | None = None
        self._given = -math.inf  # the latest time :meth:`now` returned (monotonic floor)

    def observe(self, t_vehicle: float, wall: float | None = None) -> None:
        wall = time.monotonic() if wall is None else wall
        if self.t_last is not None and t_vehicle < self.t_last - 1.0:
            self._samples.clear()
            self.rate = 1.0
            self.t_last = None
            self._given = -math.inf
        if self.t_last is not None and t_vehicle < self.t_last:
            return  # late duplicate / reordered packet: keep the newest
        self._samples.append((wall, t_vehicle))
        while len(self._samples) > 2 and wall - self._samples[0][0] > self._window:
            self._samples.popleft()
        w0, t0 = self._samples[0]
        if wall - w0 > 0.1 and t_vehicle > t0:
            self.rate = min(max((t_vehicle - t0) / (wall - w0), 1e-3), 1e4)
        self.t_last, self.wall_last = t_vehicle, wall

    @property
    def valid(self) -> bool:
        return self.t_last is not None

    def now(self, wall: float | None = None) -> float:
        """Vehicle time now; raises LinkError before the first timestamp."""
        if self.t_last is None or self.wall_last is None:
            raise LinkError("no timestamped message from the vehicle yet")
        wall = time.monotonic() if wall is None else wall
        t = self.t_last + self.rate * max(wall - self.wall_last, 0.0)
        if t < self._given:
            return self._given
        self._given = t
        return t

    def wall_for(self, dt_vehicle: float) -> float:
        """Wall seconds that ``dt_vehicle`` of vehicle time takes at the current rate."""
        return dt_vehicle / self.rate


MessageHandler = Callable[[object], None]

# ---- a fast path for the obstacle point flood -------------------------------------------
# One OBSTACLE_DISTANCE_3D per surface point, hundreds per scan: pymavlink's Python decoder
# (~30 us a message) cannot keep up with a simulator at N x real time, and the COMMAND_ACKs
# queue behind the points. MAVLink 2 frames of this one message are split out of each
# datagram here, CRC- (and signature-) checked and decoded with struct; everything else
# goes to pymavlink.

OBSTACLE_DISTANCE_3D_ID = mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE_3D
_OD3D_CRC_EXTRA = mavlink.MAVLink_obstacle_distance_3d_message.crc_extra
_OD3D = struct.Struct("<IfffffHBB")  # wire order: time_boot_ms, x, y, z, min, max, id, type, frame
_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def x25_crc(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX, via the C CRC-CCITT of binascii on bit-reversed bytes."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return int(f"{c:016b}"[::-1], 2)


def split_obstacle_points(
    data: bytes,
    decode: bool = True,
    gate: Callable[[int], bool] | None = None,
    verify: Callable[[bytes, int, int], bool] | None = None,
    allow_unsigned: bool = True,
) -> tuple[list[tuple], bytes]:
    """OBSTACLE_DISTANCE_3D frames of a datagram decoded; the rest of the bytes.

    Each decoded point is (src_system, src_component, time_boot_ms, obstacle_id, frame,
    x, y, z); a frame that fails its CRC (or its signature) gives None. With
    ``decode=False`` the frames are only skipped; ``gate(time_boot_ms)`` False skips a
    frame before its CRC (scans the receiver does not want, e.g. above its rate limit).
    Signed frames are checked by ``verify(frame, src_system, src_component)`` --
    pymavlink's own ``check_signature``, so key, replay window and stream timestamps
    are the link's -- or, without ``verify``, left to pymavlink with the rest.
    Unsigned frames are refused when ``allow_unsigned`` is False.
    """
    points: list[tuple] = []
    rest = bytearray()
    i, n = 0, len(data)
    unpack_t = struct.Struct("<I").unpack_from
    while i < n:
        if data[i] != 0xFD or i + 10 > n:
            rest += data[i:]
            break
        plen = data[i + 1]
        signed = data[i + 2] & 0x01
        end = i + 12 + plen + (13 if signed else 0)
        if end > n:
            rest += data[i:]
            break
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if msgid != OBSTACLE_DISTANCE_3D_ID or (signed and verify is None):
            rest += data[i:end]
            i = end
            continue
        if not decode or plen < 4 or (gate is not None and not gate(unpack_t(data, i + 10)[0])):
            i = end
            continue
        if signed:
            if not verify(bytes(data[i:end]), data[i + 5], data[i + 6]):
                points.append(None)
                i = end
                continue
        elif not allow_unsigned:
            points.append(None)
            i = end
            continue
        body = data[i + 1 : i + 10 + plen]
        crc = data[i + 10 + plen] | (data[i + 11 + plen] << 8)
        if x25_crc(bytes(body) + bytes((_OD3D_CRC_EXTRA,))) == crc and plen <= _OD3D.size:
            payload = bytes(data[i + 10 : i + 10 + plen]) + bytes(_OD3D.size - plen)
            tb, x, y, z, _mn, _mx, oid, _st, frame = _OD3D.unpack(payload)
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                points.append((data[i + 5], data[i + 6], tb, oid, frame, x, y, z))
        else:
            points.append(None)
        i = end
    return points, bytes(rest)


class Link:
    """A pymavlink connection with handlers per message type and a .tlog of both directions."""

    def __init__(
        self,
        connect: str,
        *,
        key: bytes | None = None,
        allow_unsigned: bool = False,
        tlog_path: str | None = None,
        source_system: int = COMMANDER_SYSTEM_ID,
        source_component: int = COMMANDER_COMPONENT_ID,
    ) -> None:
        try:
            self.conn = mavutil.mavlink_connection(
                connect,
                source_system=source_system,
                source_component=source_component,
                dialect="ardupilotmega",
                autoreconnect=True,
            )
        except OSError as exc:
            raise LinkError(f"cannot open {connect!r}: {exc}") from exc
        self.connect = connect
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.mav = self.conn.mav
        self.tlog = TlogWriter(tlog_path) if tlog_path else None
        if self.tlog is not None:
            self.mav.set_send_callback(self._log_sent)
        self.signed = key is not None
        if key is not None:
            allow = (lambda _mav, _msgid: True) if allow_unsigned else None
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow)
        self._handlers: dict[str, list[MessageHandler]] = collections.defaultdict(list)
        self._any: list[MessageHandler] = []
        self._point_handlers: list[Callable[[tuple], None]] = []
        self.point_gate: Callable[[int], bool] | None = None
        self.drop_points = False  # skip OBSTACLE_DISTANCE_3D without decoding (not used)
        # The fast path needs whole datagrams (UDP, not a TCP/serial byte stream).
        self._raw = isinstance(self.conn, mavutil.mavudp)
        self._verify = self.mav.check_signature if key is not None else None
        self._allow_unsigned = key is None or allow_unsigned
        self.received = 0
        self.bad = 0
        self.last_rx_wall: float | None = None

    def _log_sent(self, msg: object) -> None:
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    def on(self, msg_type: str, handler: MessageHandler) -> None:
        self._handlers[msg_type].append(handler)

    def on_any(self, handler: MessageHandler) -> None:
        self._any.append(handler)

    def on_obstacle_point(self, handler: Callable[[tuple], None]) -> None:
        """Decoded OBSTACLE_DISTANCE_3D points (see :func:`split_obstacle_points`).

        On links without the fast path (signed, serial) the points still arrive as
        pymavlink messages through :meth:`on`.
        """
        self._point_handlers.append(handler)

    def _dispatch(self, msg: object) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.bad += 1
            return
        self.received += 1
        self.last_rx_wall = time.monotonic()
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        for h in self._handlers.get(mtype, ()):
            h(msg)
        for h in self._any:
            h(msg)

    def _pump_raw(self, max_datagrams: int) -> int:
        n = 0
        while n < max_datagrams:
            data = self.conn.recv()
            if not data:
                break
            n += 1
            points, rest = split_obstacle_points(
                data,
                decode=not self.drop_points and bool(self._point_handlers),
                gate=self.point_gate,
                verify=self._verify,
                allow_unsigned=self._allow_unsigned,
            )
            if points:
                self.last_rx_wall = time.monotonic()
            for p in points:
                if p is None:
                    self.bad += 1
                    continue
                self.received += 1
                for h in self._point_handlers:
                    h(p)
            if rest:
                try:
                    msgs = self.mav.parse_buffer(rest) or []
                except Exception as exc:  # noqa: BLE001 - garbage must not kill the commander
                    self.bad += 1
                    if self.bad <= 3:
                        print(f"[link {self.connect}] dropped malformed input: {exc}", flush=True)
                    continue
                for msg in msgs:
                    self.conn.post_message(msg)
                    self._dispatch(msg)
        return n

    def pump(self, max_messages: int = 10000) -> int:
        """Read every message waiting, dispatch it; returns how many were read."""
        if self._raw:
            return self._pump_raw(max_messages)
        n = 0
        while n < max_messages:
            try:
                msg = self.conn.recv_msg()
            except (OSError, struct.error, ValueError, IndexError) as exc:
                # A garbage datagram must not kill the commander: count it and go on.
                self.bad += 1
                if self.bad <= 3:
                    print(f"[link {self.connect}] dropped malformed input: {exc}", flush=True)
                continue
            if msg is None:
                break
            n += 1
            self._dispatch(msg)
        return n

    def wait(self, timeout: float) -> None:
        """Block until data arrives or ``timeout`` wall seconds pass."""
        if timeout > 0:
            self.conn.select(timeout)

    def send(self, msg: object) -> None:
        self.mav.send(msg)

    def send_heartbeat(self) -> None:
        self.mav.heartbeat_send(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def close(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.tlog is not None:
                self.tlog.close()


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


def wait_heartbeat(
    link: Link,
    timeout: float,
    *,
    system_id: int | None = None,
    flavour: str | None = None,
    keepalive: Callable[[], None] | None = None,
) -> VehicleIdentity:
    """Wait up to ``timeout`` wall seconds for an autopilot heartbeat; send ours meanwhile."""
    found: list[object] = []

    def grab(msg: object) -> None:
        if not found and is_autopilot_heartbeat(msg, system_id):
            found.append(msg)

    link.on("HEARTBEAT", grab)
    deadline = time.monotonic() + timeout
    next_hb = 0.0
    while not found:
        now = time.monotonic()
        if now >= deadline:
            who = f"system {system_id}" if system_id is not None else "any vehicle"
            raise LinkError(
                f"no autopilot heartbeat from {who} on {link.connect!r} within {timeout:.0f} s"
                + (" (is signing configured the same on both sides?)" if link.signed else "")
            )
        if now >= next_hb:
            link.send_heartbeat()
            next_hb = now + 1.0
        if keepalive is not None:
            keepalive()
        link.wait(min(0.05, deadline - now))
        link.pump()
    hb = found[0]
    fl = flavour if flavour is not None else flavour_from_heartbeat(hb.autopilot)
    return VehicleIdentity(
        system_id=hb.get_srcSystem(),
        component_id=hb.get_srcComponent(),
        autopilot=hb.autopilot,
        vehicle_type=hb.type,
        flavour=fl,
    )
