"""MAVLink 2 message signing: key handling, verification policy and counters.

A signed frame carries 13 extra bytes: link id (1), timestamp (6, little endian, units
of 10 microseconds since 2015-01-01 00:00 UTC) and the first 6 bytes of
``sha256(secret_key + frame_without_signature_bytes)``. A receiver keeps the last
timestamp of each (link id, system id, component id) stream and rejects frames that
do not move it forward (replays).

We verify incoming frames ourselves rather than with pymavlink's parser: pymavlink
records a stream's timestamp before checking the signature, so one forged frame with a
large timestamp would lock the real sender out. Here only a frame with a valid
signature advances its stream.

Unsigned frames are accepted only for the message ids PX4 lets through with signing
required (``mavlink_sign_control.cpp``): RADIO_STATUS, ADSB_VEHICLE, COLLISION.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13
EPOCH_2015 = 1420070400.0  # 2015-01-01T00:00:00Z as a Unix time
PX4_UNSIGNED_ALLOWED = frozenset(
    {
        mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
        mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
        mavlink.MAVLINK_MSG_ID_COLLISION,
    }
)
# A new stream may start at most one minute behind our clock (as the MAVLink guide says).
NEW_STREAM_SLACK = 60 * 100_000


class SigningKeyError(ValueError):
    """A signing key that is not 32 bytes of hex and not a usable passphrase."""


def key_from_hex(text: str) -> bytes:
    """A 32-byte secret from 64 hex digits."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError as exc:
        raise SigningKeyError(f"signing key is not hex: {exc}") from None
    if len(key) != 32:
        raise SigningKeyError(f"signing key must be 32 bytes (64 hex digits), got {len(key)}")
    return key


def key_from_passphrase(passphrase: str) -> bytes:
    """A 32-byte secret from a passphrase: SHA-256 of its UTF-8 bytes (MAVProxy's rule)."""
    if not passphrase:
        raise SigningKeyError("empty signing passphrase")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def timestamp_now(unix_time: float | None = None) -> int:
    """Signing timestamp for a wall-clock time: 10 us units since 2015-01-01 UTC."""
    t = time.time() if unix_time is None else unix_time
    return int((t - EPOCH_2015) * 100_000)


def signature(secret_key: bytes, frame_without_sig: bytes, link_id: int, timestamp: int) -> bytes:
    """The 6-byte signature of a frame (header+payload+crc) with its link id and timestamp."""
    h = hashlib.sha256()
    h.update(secret_key)
    h.update(frame_without_sig)
    h.update(bytes([link_id]))
    h.update(timestamp.to_bytes(6, "little"))
    return h.digest()[:6]


ACCEPTED_SIGNED = "accepted_signed"
ACCEPTED_UNSIGNED = "accepted_unsigned"  # on the allow list (or signing off)
REJECTED_UNSIGNED = "rejected_unsigned"
REJECTED_BAD_SIGNATURE = "rejected_bad_signature"
REJECTED_REPLAY = "rejected_replay"


@dataclass
class SigningPolicy:
    """Verify incoming frames against one secret key; sign outgoing ones.

    ``secret_key=None`` turns signing off: every frame is accepted (as PX4 with
    MAV_SIGN_CFG=0).
    """

    secret_key: bytes | None = None
    link_id: int = 0
    allow_unsigned: frozenset[int] = PX4_UNSIGNED_ALLOWED
    counters: dict[str, int] = field(
        default_factory=lambda: {
            k: 0
            for k in (
                ACCEPTED_SIGNED,
                ACCEPTED_UNSIGNED,
                REJECTED_UNSIGNED,
                REJECTED_BAD_SIGNATURE,
                REJECTED_REPLAY,
            )
        }
    )
    _streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    _clock: int = 0

    def __post_init__(self) -> None:
        if self.secret_key is not None and len(self.secret_key) != 32:
            raise SigningKeyError("signing key must be 32 bytes")
        self._clock = timestamp_now()

    @property
    def enabled(self) -> bool:
        return self.secret_key is not None

    def check(self, frame: bytes, msg_id: int) -> str:
        """Verdict for one received frame (raw bytes of exactly one MAVLink frame)."""
        verdict = self._verdict(bytes(frame), msg_id)
        self.counters[verdict] += 1
        return verdict

    def accepted(self, verdict: str) -> bool:
        return verdict in (ACCEPTED_SIGNED, ACCEPTED_UNSIGNED)

    def _verdict(self, frame: bytes, msg_id: int) -> str:
        signed = (
            len(frame) > 10
            and frame[0] == mavlink.PROTOCOL_MARKER_V2
            and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
        )
        if self.secret_key is None:
            return ACCEPTED_UNSIGNED
        if not signed:
            return ACCEPTED_UNSIGNED if msg_id in self.allow_unsigned else REJECTED_UNSIGNED
        body, sig_block = frame[:-SIGNATURE_LEN], frame[-SIGNATURE_LEN:]
        link_id = sig_block[0]
        ts = int.from_bytes(sig_block[1:7], "little")
        expected = signature(self.secret_key, body, link_id, ts)
        if not hmac.compare_digest(expected, sig_block[7:]):
            return REJECTED_BAD_SIGNATURE
        key = (link_id, frame[5], frame[6])  # link, source system, source component
        last = self._streams.get(key)
        if last is not None and ts <= last:
            return REJECTED_REPLAY
        if last is None and ts + NEW_STREAM_SLACK < self._clock:
            return REJECTED_REPLAY
        self._streams[key] = ts
        self._clock = max(self._clock, ts)
        return ACCEPTED_SIGNED

    def setup_outgoing(self, mav: mavlink.MAVLink) -> None:
        """Make a pymavlink encoder sign what it sends with our key and link id."""
        if self.secret_key is None:
            return
        mav.signing.secret_key = self.secret_key
        mav.signing.link_id = self.link_id
        mav.signing.timestamp = max(timestamp_now(), self._clock)
        mav.signing.sign_outgoing = True
