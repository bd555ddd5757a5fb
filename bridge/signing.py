"""MAVLink 2 signing on the commander's links: the key, and a verifier that checks first.

A signed frame ends in 13 bytes: link id, a 48-bit timestamp (10 µs units since
2015-01-01 UTC) and the first 6 bytes of sha256(key + frame up to the timestamp).
The MAVLink guide's rules: a stream (link id, system, component) must move its
timestamp forward; a new stream may start at most one minute behind our clock; our
clock follows the newest *correctly signed* timestamp.

pymavlink's ``MAVLink.check_signature`` stores a stream's timestamp before it
compares the signature, so one forged frame without the key, claiming the
vehicle's ids with a timestamp near 2^48, makes every later real frame a "replay"
(issue 14). :class:`SignatureVerifier` replaces it on our links: nothing is stored
unless the signature is right, and a signed timestamp more than a minute ahead of
our wall clock is refused too (a key holder's frame one year ahead would otherwise
lock out every later stream).
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections.abc import Callable

EPOCH_2015 = 1420070400.0  # 2015-01-01T00:00:00Z as a Unix time
UNITS_PER_S = 100_000
NEW_STREAM_SLACK = 60 * UNITS_PER_S  # the guide's one minute behind
FUTURE_SLACK = 60 * UNITS_PER_S  # at most a minute ahead of our wall clock
_TS = struct.Struct("<IH")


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


def timestamp_now(unix_time: float | None = None) -> int:
    """The signing timestamp of a wall-clock time: 10 µs units since 2015-01-01 UTC."""
    t = time.time() if unix_time is None else unix_time
    return int(max(t - EPOCH_2015, 0.0) * UNITS_PER_S)


class SignatureVerifier:
    """``check_signature(msgbuf, src_system, src_component)`` for one pymavlink ``MAVLink``.

    Uses the key, stream table and clock of ``mav.signing`` (so pymavlink's signing of
    outgoing frames is unchanged); counts each verdict in :attr:`counts`.
    """

    def __init__(
        self,
        mav: object,
        *,
        future_slack: int = FUTURE_SLACK,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.mav = mav
        self.future_slack = future_slack
        self.wall = wall
        self.counts = {"accepted": 0, "bad_signature": 0, "replay": 0, "future": 0, "short": 0}

    def __call__(self, msgbuf: bytes | bytearray, src_system: int, src_component: int) -> bool:
        verdict = self.verdict(bytes(msgbuf), src_system, src_component)
        self.counts[verdict] += 1
        return verdict == "accepted"

    def verdict(self, frame: bytes, src_system: int, src_component: int) -> str:
        signing = self.mav.signing
        if len(frame) < 13 or signing.secret_key is None:
            return "short"
        link_id = frame[-13]
        lo, hi = _TS.unpack(frame[-12:-6])
        ts = lo + (hi << 32)
        expected = hashlib.sha256(signing.secret_key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            return "bad_signature"
        # Only a correctly signed frame gets here, so only a key holder can be early.
        if ts > timestamp_now(self.wall()) + self.future_slack:
            return "future"
        stream = (link_id, src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if last is not None and ts <= last:
            return "replay"
        if last is None and ts + NEW_STREAM_SLACK < signing.timestamp:
            return "replay"
        signing.stream_timestamps[stream] = ts
        signing.timestamp = max(signing.timestamp, ts)
        return "accepted"
