"""The .tlog writer: both directions of a link, as ground stations and pymavlink read them."""

from __future__ import annotations

import struct
import time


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
