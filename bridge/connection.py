"""One MAVLink link to one vehicle: open it, dispatch messages by type, send, log both ways.

pymavlink does the wire format (ardupilotmega dialect, MAVLink 2, :mod:`bridge.wire`).
The concerns around it live beside this module: who answered (:mod:`bridge.identity`),
signing and its verifier (:mod:`bridge.signing`), the .tlog (:mod:`bridge.tlog`), the
vehicle clock (:mod:`bridge.clock`), the obstacle points' fast frame parser
(:mod:`bridge.framing`). Their names are re-exported here for the callers that
import them from the link.
"""

from __future__ import annotations

import collections
import struct
import time
from collections.abc import Callable
from time import perf_counter_ns

from bridge.clock import VehicleClock
from bridge.flavours import ARDUPILOT, FLAVOURS, PX4
from bridge.framing import (
    OBSTACLE_DISTANCE_3D_ID,
    PointBatch,
    decode_frames,
    decode_point_datagram,
    looks_like_points,
    split_obstacle_points,
    x25_crc,
)
from bridge.identity import (
    COMMANDER_COMPONENT_ID,
    COMMANDER_SYSTEM_ID,
    VehicleIdentity,
    flavour_from_heartbeat,
    identity_from_heartbeat,
    is_autopilot_heartbeat,
)
from bridge.signing import SignatureVerifier, signing_key
from bridge.tlog import TlogWriter
from bridge.wire import LinkError, mavlink, mavutil

# Point datagrams held for one decode (Link._pump_raw) at most: a scan is a dozen or
# two; a stream of points with no gap is still decoded in bounded pieces.
MAX_HELD_POINT_DATAGRAMS = 256

__all__ = [
    "ARDUPILOT",
    "COMMANDER_COMPONENT_ID",
    "COMMANDER_SYSTEM_ID",
    "FLAVOURS",
    "OBSTACLE_DISTANCE_3D_ID",
    "PX4",
    "Link",
    "LinkError",
    "PointBatch",
    "SignatureVerifier",
    "TlogWriter",
    "VehicleClock",
    "VehicleIdentity",
    "flavour_from_heartbeat",
    "is_autopilot_heartbeat",
    "mavlink",
    "mavutil",
    "signing_key",
    "split_obstacle_points",
    "wait_heartbeat",
    "x25_crc",
]

MessageHandler = Callable[[object], None]


def _NONE(_time_boot_ms: int) -> bool:
    """A point gate that refuses every scan (points nobody reads are not decoded)."""
    return False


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
        # pymavlink's own check stores a stream's timestamp before the signature is checked
        # (one forged frame locks the vehicle out): every signed frame, the obstacle
        # points' fast path included, goes through ours instead.
        self.verifier = SignatureVerifier(self.mav) if key is not None else None
        if self.verifier is not None:
            self.mav.check_signature = self.verifier
        self._handlers: dict[str, list[MessageHandler]] = collections.defaultdict(list)
        self._any: list[MessageHandler] = []
        self._point_handlers: list[Callable[[tuple], None]] = []
        self._batch_handlers: list[Callable[[PointBatch], None]] = []
        self.point_gate: Callable[[int], bool] | None = None
        self.drop_points = False  # skip OBSTACLE_DISTANCE_3D without decoding (not used)
        # The fast path needs whole datagrams (UDP, not a TCP/serial byte stream).
        self._raw = isinstance(self.conn, mavutil.mavudp)
        self._verify = self.verifier
        self._allow_unsigned = key is None or allow_unsigned
        # Unsigned links only: with a key, pymavlink's decode applies the signing policy.
        self._fast_frames = self._raw and key is None
        self.received = 0
        self.bad = 0
        # Point datagrams read and not decoded yet (see _pump_raw).
        self._grams: list[bytes] = []
        self.last_rx_wall: float | None = None
        self.rx_ns = 0  # perf_counter_ns when the newest datagram was read (timelines)
        self.tx_ns = 0  # ... and when the newest message was handed to the socket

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

    def on_obstacle_points(self, handler: Callable[[PointBatch], None]) -> None:
        """The same points as :meth:`on_obstacle_point`, a datagram's worth at a time."""
        self._batch_handlers.append(handler)

    def _points(self, batch: PointBatch | None, points: list[tuple | None]) -> None:
        """Hand decoded points to the handlers: ``batch`` (fast path) or ``points``."""
        if batch is not None:
            self.bad += batch.bad
            ok = len(batch)
        else:
            ok = sum(p is not None for p in points)
            self.bad += len(points) - ok
        if not ok:
            return
        self.last_rx_wall = time.monotonic()  # only frames that passed their checks
        self.received += ok
        if batch is None and self._batch_handlers:
            batch = PointBatch.from_tuples([p for p in points if p is not None])
        for h in self._batch_handlers:
            h(batch)
        if self._point_handlers:
            for p in batch.tuples() if batch is not None else points:
                if p is not None:
                    for h in self._point_handlers:
                        h(p)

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

    def _flush_point_datagrams(self, grams: list[bytes], decode: bool) -> None:
        """Datagrams that looked like nothing but points, decoded together (a scan is
        ~30 of them in a row); any that is not after all goes frame by frame."""
        if not grams:
            return
        batch = decode_point_datagram(b"".join(grams), self.point_gate if decode else _NONE)
        if batch is not None:
            self._points(batch, [])
        else:
            for data in grams:
                self._datagram(data, decode)
        grams.clear()

    def _pump_raw(self, max_datagrams: int) -> int:
        """Read and dispatch; point datagrams are held and decoded together when the
        next other datagram comes (in arrival order, before it), when a pump finds the
        socket idle, or at :meth:`flush_points`. A simulator sends a scan as a dozen
        datagrams ahead of its state: decoded as they trickled in, a scan took 3-4
        decodes of ~55 us fixed cost each, and that work took the CPU from the
        simulator still sending it."""
        n = 0
        decode = self._decode_points()
        grams = self._grams
        while n < max_datagrams:
            data = self.conn.recv()
            if not data:
                break
            self.rx_ns = perf_counter_ns()
            n += 1
            if self._allow_unsigned and looks_like_points(data):
                grams.append(data)
                continue
            # In arrival order: the points before a pose or a state that came after them.
            self._flush_point_datagrams(grams, decode)
            self._datagram(data, decode)
        if n == 0 or len(grams) >= MAX_HELD_POINT_DATAGRAMS:
            self._flush_point_datagrams(grams, decode)
        return n

    def _decode_points(self) -> bool:
        return not self.drop_points and bool(self._point_handlers or self._batch_handlers)

    def flush_points(self) -> None:
        """Hand the point datagrams read so far to the handlers (before a tick reads them)."""
        if self._grams:
            self._flush_point_datagrams(self._grams, self._decode_points())

    def _datagram(self, data: bytes, decode: bool) -> None:
        """One datagram the frame-by-frame way: points split out, the rest to pymavlink."""
        points, rest = split_obstacle_points(
            data,
            decode=decode,
            gate=self.point_gate,
            verify=self._verify,
            allow_unsigned=self._allow_unsigned,
        )
        if points:
            self._points(None, points)
        if not rest:
            return
        if self._fast_frames:
            msgs, rest = decode_frames(rest)
            # Without pymavlink's post_message (~10 us a message, ~8 a lockstep tick):
            # its per-system message table, loss count and mode string are for
            # recv_match and wait_heartbeat, which the commander does not use (its
            # handlers keep what it reads); signed links, whose link id it learns, do
            # not come this way.
            for msg in msgs:
                self._dispatch(msg)
            if not rest:
                return
        try:
            msgs = self.mav.parse_buffer(rest) or []
        except Exception as exc:  # noqa: BLE001 - garbage must not kill the commander
            self.bad += 1
            if self.bad <= 3:
                print(f"[link {self.connect}] dropped malformed input: {exc}", flush=True)
            return
        for msg in msgs:
            self.conn.post_message(msg)
            self._dispatch(msg)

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
        self.tx_ns = perf_counter_ns()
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
    return identity_from_heartbeat(found[0], flavour)
