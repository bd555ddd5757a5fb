"""The real simulator (``python -m sim.sitl.cli``) for a test, on free loopback ports.

The launcher is ``flightlab.processes`` (one for the demo, the tests and the
benchmarks); this module keeps the tests' import path::

    from tests.sitl_process import SitlProcess

    with SitlProcess("crossing-fast", vehicles=2, speed=5.0) as sitl:
        mav = sitl.mav(0)               # pymavlink connection to vehicle 0 (sysid 1)
        msg = sitl.recv(0, "LOCAL_POSITION_NED", timeout=2.0)
    print(sitl.exit_stats)              # the simulator's FLIGHTVF-SIM EXIT counters
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before anything imports pymavlink

from flightlab.processes import (  # noqa: E402
    CLIENT_COMPID,
    CLIENT_SYSID,
    EXIT,
    GCS_RCVBUF_BYTES,
    PREARM_BIT,
    READY,
    ROOT,
    TEST_RATES,
    ChildProcess,
    SitlError,
    SitlProcess,
    free_udp_ports,
)

__all__ = [
    "CLIENT_COMPID",
    "CLIENT_SYSID",
    "EXIT",
    "GCS_RCVBUF_BYTES",
    "PREARM_BIT",
    "READY",
    "ROOT",
    "TEST_RATES",
    "ChildProcess",
    "SitlError",
    "SitlProcess",
    "free_udp_ports",
]
