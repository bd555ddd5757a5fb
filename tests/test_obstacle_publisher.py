"""The obstacle publisher on a real World and a real UDP link (sim/sitl/obstacle_publisher.py):
the rate point scans go out at, as a lockstep flight publishes them (once a tick)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from bridge.framing import decode_point_datagram
from sim.sitl.link import UdpLink
from sim.sitl.obstacle_publisher import ObstaclePublisher
from sim.world import World


@pytest.fixture
def rig():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    link = UdpLink("api0", ("127.0.0.1", 0), rx.getsockname())
    world = World("paper-3d-dynamic", n_vehicles=1)
    yield world, link, rx
    world.close()
    link.close()
    rx.close()


def _scan_times(rx: socket.socket) -> set[int]:
    times: set[int] = set()
    while True:
        try:
            data = rx.recv(65535)
        except BlockingIOError:
            return times
        batch = decode_point_datagram(data)
        if batch is not None:
            times.update(batch.time_boot_ms.tolist())


@pytest.mark.parametrize("tick_s, rate", [(0.04, 10.0), (1 / 60, 10.0), (0.04, 4.0)])
def test_point_scans_go_out_at_the_configured_rate(rig, tick_s, rate):
    """Judged at tick times, the rate limit of before sent a scan at the first tick after
    each period had passed from the last send: at 25 Hz ticks and 10 Hz asked, 8.3 Hz
    (a 120 ms period). The phase is kept: the mean rate is the one asked."""
    world, link, rx = rig
    pub = ObstaclePublisher(world, 0, link, point_rate=rate)
    steps = max(1, round(tick_s / world.dt))
    seconds = 10.0
    times: set[int] = set()
    for _ in range(int(seconds / (steps * world.dt))):
        world.step(steps)
        pub.publish(world.t)
        times |= _scan_times(rx)
    # every scan sent is a distinct sensor sample, stamped with its time
    assert len(times) == pytest.approx(rate * seconds, abs=1.5)
    # No burst: a late scan shortens the next interval by its lateness, no more; in any
    # second at most one scan above the rate.
    stamps = np.array(sorted(times)) * 1e-3
    in_a_second = np.searchsorted(stamps, stamps + 1.0, side="left") - np.arange(len(stamps))
    assert in_a_second.max() <= rate + 1
