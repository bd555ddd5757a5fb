"""Fly a mission with the real simulator and the real commander, as two processes.

The harness is ``flightlab.flights`` (shared with the benchmarks); this module keeps
the tests' import path and plugs in the tests' fault-injecting UDP proxy::

    from tests.flight_harness import fly

    res = fly(tmp_path, "paper-2d-static", MISSION_TOML, duration=10)
    assert res.rc == 0, res.text
    assert res.truth["collisions"] == 0        # the simulator's ground truth
    err = res.path_error()                     # true distance to c(s, t) per truth row

``proxy=dict(loss=..., jitter=..., seed=..., transform=...)`` puts a
:class:`tests.udp_proxy.UdpProxy` between each vehicle and the commander.
"""

from __future__ import annotations

from pathlib import Path

from flightlab.flights import (
    DEFAULT_RATE,
    DEFAULT_SPEED,
    Flight,
    FlightResult,
    load_result,
    path_error,
    read_truth,
    truth_min,
)
from flightlab.flights import fly as _fly
from flightlab.processes import ROOT, CommanderProcess, SitlProcess, free_udp_ports
from tests.udp_proxy import UdpProxy

__all__ = [
    "DEFAULT_RATE",
    "DEFAULT_SPEED",
    "ROOT",
    "CommanderProcess",
    "Flight",
    "FlightResult",
    "SitlProcess",
    "fly",
    "free_udp_ports",
    "load_result",
    "path_error",
    "read_truth",
    "truth_min",
]


def fly(tmp_path: Path, scenario: str, mission: str, **kw) -> FlightResult:
    """:func:`flightlab.flights.fly` with ``proxy=`` served by the tests' ``UdpProxy``."""
    if kw.get("proxy") is not None:
        kw.setdefault("proxy_factory", UdpProxy)
    return _fly(tmp_path, scenario, mission, **kw)
