"""The fault-injection proxy itself: it relays, it loses what it is told to, and outages block."""

import socket
import time

import pytest

from tests.sitl_process import free_udp_ports
from tests.udp_proxy import UdpProxy


def _pair():
    listen, forward = free_udp_ports(2)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(1.0)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", forward))
    client.settimeout(1.0)
    return listen, forward, vehicle, client


def _drain(sock, deadline=0.3):
    got = []
    sock.settimeout(0.05)
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        try:
            got.append(sock.recvfrom(65535))
        except TimeoutError:
            pass
    return got


def test_relays_both_directions():
    listen, forward, vehicle, client = _pair()
    with UdpProxy(listen, forward):
        vehicle.sendto(b"telemetry", ("127.0.0.1", listen))
        data, proxy_addr = client.recvfrom(100)
        assert data == b"telemetry"
        client.sendto(b"setpoint", proxy_addr)
        assert vehicle.recvfrom(100)[0] == b"setpoint"
    vehicle.close()
    client.close()


def test_loss_rate_is_close_to_requested():
    listen, forward, vehicle, client = _pair()
    with UdpProxy(listen, forward, loss=0.2, seed=3) as proxy:
        received = []
        for i in range(1000):
            vehicle.sendto(str(i).encode(), ("127.0.0.1", listen))
            if i % 50 == 49:
                # Read as we go: a socket buffer holds only a few hundred datagrams.
                received += _drain(client, 0.05)
        received += _drain(client, 0.3)
        # 1000 trials at p = 0.2: sd = 12.6, so +-60 is ~5 sigma.
        assert 140 <= proxy.stats.dropped_loss <= 260
        assert len(received) == proxy.stats.forwarded == 1000 - proxy.stats.dropped_loss
    vehicle.close()
    client.close()


def test_outage_drops_everything_then_recovers():
    listen, forward, vehicle, client = _pair()
    with UdpProxy(listen, forward) as proxy:
        proxy.outage(0.3)
        for _ in range(10):
            vehicle.sendto(b"x", ("127.0.0.1", listen))
        assert _drain(client, 0.1) == []
        time.sleep(0.3)
        vehicle.sendto(b"back", ("127.0.0.1", listen))
        assert client.recvfrom(100)[0] == b"back"
        assert proxy.stats.dropped_outage == 10
    vehicle.close()
    client.close()


def test_jitter_delays_within_bound():
    listen, forward, vehicle, client = _pair()
    with UdpProxy(listen, forward, jitter=0.05, seed=1):
        t0 = time.monotonic()
        vehicle.sendto(b"x", ("127.0.0.1", listen))
        client.recvfrom(100)
        assert time.monotonic() - t0 < 0.5
    vehicle.close()
    client.close()


def test_rejects_bad_settings():
    with pytest.raises(ValueError, match="loss"):
        UdpProxy(*free_udp_ports(2), loss=1.5)
    with pytest.raises(ValueError, match="loopback"):
        UdpProxy(*free_udp_ports(2), host="10.0.0.1")


def test_transform_rewrites_or_drops_one_direction():
    def transform(direction, data):
        if direction != "down":
            return data
        return None if data.startswith(b"drop") else data.upper()

    listen, forward, vehicle, client = _pair()
    with UdpProxy(listen, forward, transform=transform) as proxy:
        for msg in (b"keep", b"drop me", b"also"):
            vehicle.sendto(msg, ("127.0.0.1", listen))
        got = [d for d, _ in _drain(client, 0.3)]
        assert got == [b"KEEP", b"ALSO"]
        assert proxy.stats.dropped_transform == 1
    vehicle.close()
    client.close()
