"""One UDP MAVLink 2 link: a bound socket, an encoder per component, a robust decoder.

Every datagram is decoded on its own (UDP carries whole frames): bytes left at the end
of a datagram are a truncated frame and are dropped, so garbage can never swallow the
start of the next good datagram. Undecodable data is counted and logged (rate limited),
never raised. Signing is checked on the raw frame bytes by :class:`SigningPolicy`.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from dataclasses import dataclass, field
from operator import attrgetter
from time import perf_counter_ns

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightvf.mavlink_records import FrameDecoder
from sim.sitl.signing import SigningPolicy

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535
# A MAVLink 2 frame is at most 280 bytes; a datagram may carry several, but anything
# this large is garbage (and parsing it byte by byte would stall the vehicle).
MAX_ACCEPTED_DATAGRAM = 8192
RCVBUF_BYTES = 1 << 20
_MARKERS = (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)
# Frames sent inside a bundle share datagrams up to this size (under a typical MTU).
# MAVLink over UDP allows several whole frames to a datagram (pymavlink, MAVSDK and
# QGroundControl parse a datagram frame by frame); ArduPilot packetises its UDP output on
# frame boundaries like this, PX4 sends one frame per datagram. The messages on the wire
# are the same either way.
MAX_BUNDLE_BYTES = 1400
PEER_TIMEOUT_S = 10.0  # wall seconds a peer that spoke to us keeps getting our streams
MAX_PEERS = 4


_HEADER = struct.Struct("<BBBBBBBHB")  # MAVLink 2: magic, len, flags x2, seq, ids, msgid
_CRC = struct.Struct("<H")
_pack_plans: dict[type, tuple | None] = {}


def _pack_plan(cls) -> tuple | None:
    """(struct, crc extra byte, wire-ordered fields with their array length, id, getter)
    of a message class; None for one with text fields, or not the dialect's own class for
    its id (a subclass with its own ``pack``, e.g. TIMESYNC with its extension fields):
    those keep pymavlink's packer. ``getter(msg)``: the wire-ordered values at once for a
    class without arrays (the tick's state messages), else None."""
    if cls not in _pack_plans:
        plan = None
        if "char" not in cls.fieldtypes and mavlink.mavlink_map.get(cls.id) is cls:
            lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
            names = tuple((name, lengths[name]) for name in cls.ordered_fieldnames)
            getter = None
            if not any(length for _name, length in names):
                one = attrgetter(*cls.ordered_fieldnames)
                getter = one if len(names) > 1 else (lambda m, one=one: (one(m),))
            plan = (cls.unpacker, bytes((cls.crc_extra,)), names, cls.id, getter)
        _pack_plans[cls] = plan
    return _pack_plans[cls]


def pack_frame(msg: mavlink.MAVLink_message, seq: int, sysid: int, compid: int) -> bytes | None:
    """The unsigned MAVLink 2 frame pymavlink's encoder would send, byte for byte, or
    None for a message this packer leaves to pymavlink (see :func:`_pack_plan`).

    pymavlink's generated pack costs ~15 us a message (60 for ODOMETRY's covariances);
    every lockstep tick sends about eight: struct, the trailing-zero trim of MAVLink 2
    and the same C CRC (fastcrc's mcrf4xx, with the message's CRC extra) do the same.
    """
    plan = _pack_plans.get(type(msg)) or _pack_plan(type(msg))
    if plan is None:
        return None
    unpacker, crc_extra, names, msgid, getter = plan  # the class's id: a field may be "id"
    if getter is not None:
        payload = unpacker.pack(*getter(msg))
    else:
        values: list = []
        for name, length in names:
            v = getattr(msg, name)
            if length:
                values.extend(v)
            else:
                values.append(v)
        payload = unpacker.pack(*values)
    payload = payload.rstrip(b"\x00") or payload[:1]
    head = _HEADER.pack(0xFD, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    body = head + payload
    return body + _CRC.pack(mavlink.mcrf4xx(body[1:] + crc_extra, 0xFFFF))


class _ByteSink:
    """File-like target for pymavlink's encoder: keeps the last packed frame."""

    def __init__(self) -> None:
        self.data = b""

    def write(self, buf: bytes) -> None:
        self.data = bytes(buf)


@dataclass
class LinkStats:
    datagrams: int = 0
    frames: int = 0
    bad_data: int = 0
    truncated: int = 0
    rejected_signature: int = 0
    sent: int = 0  # datagrams
    send_errors: int = 0
    last_bad_reason: str = ""
    by_reason: dict[str, int] = field(default_factory=dict)

    def bad(self, reason: str) -> None:
        self.bad_data += 1
        self.last_bad_reason = reason
        key = reason.split(" ")[0:3]
        k = " ".join(key)
        self.by_reason[k] = self.by_reason.get(k, 0) + 1


@dataclass
class Received:
    """A decoded, signature-checked message and where it came from."""

    msg: mavlink.MAVLink_message
    addr: tuple[str, int]
    link: UdpLink
    signed: bool


class UdpLink:
    """A MAVLink link over UDP.

    ``local`` is the (host, port) we bind (port 0: any free port), ``remote`` the
    (host, port) our streams go to (None: only peers that talked to us). Replies go to
    whoever asked.
    """

    def __init__(
        self,
        name: str,
        local: tuple[str, int],
        remote: tuple[str, int] | None,
        signing: SigningPolicy | None = None,
    ) -> None:
        self.name = name
        self.remote = remote
        self.signing = signing or SigningPolicy()
        self.stats = LinkStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError:
            pass
        self.sock.bind(local)
        self.local = self.sock.getsockname()
        self._sink = _ByteSink()
        self._encoders: dict[tuple[int, int], mavlink.MAVLink] = {}
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._peers: dict[tuple[str, int], float] = {}
        self._last_warn = 0.0
        # Called with every frame sent and every accepted frame received (a .tlog).
        self.recorder = None
        # addr -> frames waiting for one datagram, while a bundle is open (None: closed).
        self._bundle: dict[tuple[str, int], bytearray] | None = None
        self._bundle_dests: list[tuple[str, int]] | None = None
        self.rx_ns = 0  # perf_counter_ns when the newest datagram was read (timelines)
        # ... and when the newest was handed to sendto: a sendto that wakes the reader may
        # return only after the reader ran (on a busy box), which is the reader's time.
        self.tx_ns = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # -- sending ---------------------------------------------------------------

    def _encoder(self, sysid: int, compid: int) -> mavlink.MAVLink:
        enc = self._encoders.get((sysid, compid))
        if enc is None:
            enc = mavlink.MAVLink(self._sink, srcSystem=sysid, srcComponent=compid)
            self.signing.setup_outgoing(enc)
            self._encoders[(sysid, compid)] = enc
        return enc

    def pack(self, msg: mavlink.MAVLink_message, sysid: int, compid: int) -> bytes:
        enc = self._encoder(sysid, compid)
        if not enc.signing.sign_outgoing:
            buf = pack_frame(msg, enc.seq, sysid, compid)
            if buf is not None:
                # The encoder's sequence, so frames of both packers interleave in order.
                enc.seq = (enc.seq + 1) % 256
                enc.total_packets_sent += 1
                enc.total_bytes_sent += len(buf)
                return buf
        enc.send(msg)
        return self._sink.data

    def destinations(self) -> list[tuple[str, int]]:
        """The configured remote plus peers that sent us an accepted message lately (the
        same list for every message of an open bundle: nothing is received meanwhile)."""
        if self._bundle is not None and self._bundle_dests is not None:
            return self._bundle_dests
        now = time.monotonic()
        for addr in [a for a, t in self._peers.items() if now - t > PEER_TIMEOUT_S]:
            del self._peers[addr]
        out = [] if self.remote is None else [self.remote]
        out += [a for a in self._peers if a != self.remote]
        if self._bundle is not None:
            self._bundle_dests = out
        return out

    def send(
        self,
        msg: mavlink.MAVLink_message,
        sysid: int,
        compid: int,
        to: tuple[str, int] | None = None,
    ) -> None:
        """Send to one address, or (``to=None``) to every destination."""
        buf = self.pack(msg, sysid, compid)
        if self.recorder is not None:
            self.recorder(buf)
        for addr in [to] if to is not None else self.destinations():
            self.send_raw(buf, addr)

    def begin_bundle(self) -> None:
        """Collect what is sent from now on into as few datagrams as fit, per address,
        until :meth:`flush_bundle`: one datagram a round instead of one per message (each
        sendto wakes the receiver; a lockstep tick's telemetry costs the commander one
        read)."""
        if self._bundle is None:
            self._bundle = {}
            self._bundle_dests = None

    def flush_bundle(self) -> None:
        """Send the open bundle's datagrams and close it."""
        bundle, self._bundle = self._bundle, None
        for addr, buf in (bundle or {}).items():
            if buf:
                self._sendto(bytes(buf), addr)

    def send_now(self, buf: bytes, addr: tuple[str, int]) -> None:
        """Send at once, ahead of an open bundle."""
        self._sendto(buf, addr)

    def send_raw(self, buf: bytes, addr: tuple[str, int]) -> None:
        bundle = self._bundle
        if bundle is None:
            self._sendto(buf, addr)
            return
        pending = bundle.get(addr)
        if pending is None:
            bundle[addr] = bytearray(buf)
            return
        if len(pending) + len(buf) > MAX_BUNDLE_BYTES:
            self._sendto(bytes(pending), addr)
            pending.clear()
        pending += buf

    def _sendto(self, buf: bytes, addr: tuple[str, int]) -> None:
        self.tx_ns = perf_counter_ns()
        try:
            self.sock.sendto(buf, addr)
            self.stats.sent += 1
        except OSError:
            # ICMP port-unreachable from a peer that went away, or a full buffer: a
            # link must never take the vehicle down.
            self.stats.send_errors += 1

    # -- receiving -------------------------------------------------------------

    def receive(self, max_datagrams: int = 4096) -> list[Received]:
        """Drain up to ``max_datagrams`` from the socket; returns accepted messages."""
        out: list[Received] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # e.g. ECONNREFUSED reported for an earlier send; nothing to read.
                continue
            self.rx_ns = perf_counter_ns()
            self.stats.datagrams += 1
            out.extend(self.decode_datagram(data, addr))
        return out

    def decode_datagram(self, data: bytes, addr: tuple[str, int]) -> list[Received]:
        if len(data) > MAX_ACCEPTED_DATAGRAM:
            self._bad(f"oversized datagram ({len(data)} bytes)", addr)
            return []
        start = _first_marker(data, 0)
        if start < 0:
            if data:
                self._bad("no MAVLink start marker in datagram", addr)
            return []
        if start > 0:
            self._bad(f"bad prefix ({start} bytes)", addr)
            data = data[start:]
        out: list[Received] = []
        # Unsigned MAVLink 2 frames of the dialect first, without pymavlink's byte-wise
        # parser (~60 us for the setpoint of every lockstep tick); from the first frame
        # it does not take on (signed, MAVLink 1, a bad CRC, cut, unknown) pymavlink
        # parses the rest as before, so every kind of damage is still counted the same.
        msgs, rest = decode_frames(data)
        for m in msgs:
            self._accept(m, addr, out)
        if not rest:
            return out
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        chunk: bytes = rest
        while True:
            try:
                m = p.parse_char(chunk)
            except Exception as exc:  # pymavlink raises more than MAVError on hostile input
                self._bad(f"decode error {type(exc).__name__}: {exc}", addr)
                break
            chunk = b""
            if m is None:
                break
            if isinstance(m, mavlink.MAVLink_bad_data):
                self._bad(f"bad data {m.reason}", addr)
                continue
            if m.get_type() == "UNKNOWN" or isinstance(m, mavlink.MAVLink_unknown):
                self._bad(f"unknown message id {m.get_msgId()}", addr)
                continue
            self._accept(m, addr, out)
        if p.buf_len() > 0:
            self.stats.truncated += 1
            self._warn(f"{self.name}: dropped {p.buf_len()} trailing bytes from {addr}")
        return out

    def _accept(self, m: mavlink.MAVLink_message, addr: tuple[str, int], out: list) -> None:
        """A whole, checked frame: the signing policy's verdict, the peer, the record."""
        self.stats.frames += 1
        verdict = self.signing.check(m.get_msgbuf(), m.get_msgId())
        if not self.signing.accepted(verdict):
            self.stats.rejected_signature += 1
            self._warn(f"{self.name}: {verdict} {m.get_type()} from {addr}")
            return
        self._peers[addr] = time.monotonic()
        if len(self._peers) > MAX_PEERS:
            oldest = min(self._peers, key=self._peers.get)
            del self._peers[oldest]
        if self.recorder is not None:
            self.recorder(m.get_msgbuf())
        out.append(Received(m, addr, self, verdict == "accepted_signed"))

    def _bad(self, reason: str, addr: tuple[str, int]) -> None:
        self.stats.bad(reason)
        self._warn(f"{self.name}: rejected frame from {addr}: {reason}")

    def _warn(self, text: str) -> None:
        # Rate limited: a fuzzer must not turn the log into the bottleneck.
        now = time.monotonic()
        if now - self._last_warn > 1.0:
            self._last_warn = now
            log.warning(
                "%s (bad=%d truncated=%d sig=%d so far)",
                text,
                self.stats.bad_data,
                self.stats.truncated,
                self.stats.rejected_signature,
            )


def _first_marker(data: bytes, start: int) -> int:
    """Index of the first MAVLink start byte at or after ``start``, or -1."""
    hits = [i for i in (data.find(bytes([m]), start) for m in _MARKERS) if i >= 0]
    return min(hits) if hits else -1


# Whole unsigned MAVLink 2 frames decoded as pymavlink does, without its per-byte parser
# (the commander reads its traffic with the same decoder).
decode_frames = FrameDecoder(mavlink).decode
