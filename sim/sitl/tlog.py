"""The vehicle's own .tlog, stamped with the vehicle clock.

A .tlog is each MAVLink frame behind an 8-byte big-endian UNIX time in microseconds
(what pymavlink's tools, MAVProxy and QGroundControl replay). The stamp here is the
*vehicle* clock: start wall time + simulated time, the clock SYSTEM_TIME reports and
from which time_boot_ms, TIMESYNC and every message timestamp come. So at ``--speed
15`` one simulated second is one second of log, and a replayed log reads like the
flight (mavlogdump's times agree with time_boot_ms and SYSTEM_TIME), instead of
wall time squeezing 15 s of flight into one.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path

_STAMP = struct.Struct(">Q")


class VehicleTlog:
    """Appends frames (both directions) with the vehicle-clock stamp."""

    def __init__(self, path: str | Path, clock: Callable[[], float]) -> None:
        self.path = Path(path)
        self.clock = clock
        self.frames = 0
        self._f = open(self.path, "wb")  # noqa: SIM115 (closed in close())

    def write(self, frame: bytes) -> None:
        if self._f.closed:
            return
        self._f.write(_STAMP.pack(max(0, int(self.clock() * 1e6))) + bytes(frame))
        self.frames += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()
