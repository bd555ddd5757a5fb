"""A loopback UDP proxy that degrades a MAVLink link on purpose: loss, jitter, outages.

It sits between a vehicle (which sends to ``listen_port``) and a client
(listening on ``forward_port``), relays both directions, and drops or delays
datagrams by a seeded random generator so that fault-injection flights are
reproducible. Loopback only, and it stops by itself when asked or when the
``with`` block ends.
"""

from __future__ import annotations

import heapq
import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

LOOPBACK = "127.0.0.1"


@dataclass
class ProxyStats:
    forwarded: int = 0
    dropped_loss: int = 0
    dropped_outage: int = 0
    dropped_transform: int = 0
    by_direction: dict[str, int] = field(default_factory=lambda: {"up": 0, "down": 0})


class UdpProxy:
    """Relay datagrams between a vehicle and a client with loss, jitter and outages.

    ``down`` is vehicle -> client (telemetry), ``up`` is client -> vehicle
    (commands, setpoints). Loss drops each datagram independently with
    probability ``loss``; jitter delays it by a uniform draw in
    ``[0, jitter]`` seconds (so datagrams may be reordered, as on a real
    radio link); an outage drops everything until it ends.
    """

    def __init__(
        self,
        listen_port: int,
        forward_port: int,
        *,
        loss: float = 0.0,
        jitter: float = 0.0,
        seed: int = 0,
        host: str = LOOPBACK,
        transform=None,
    ) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {loss}")
        if jitter < 0.0:
            raise ValueError(f"jitter must be >= 0 s, got {jitter}")
        if not host.startswith("127."):
            raise ValueError(f"the proxy is for loopback only, got host {host}")
        self.loss = loss
        self.jitter = jitter
        # transform(direction, data) -> bytes | None: rewrite a datagram (or drop it: None)
        # before loss and jitter, e.g. to corrupt or thin out one kind of message.
        self.transform = transform
        self.stats = ProxyStats()
        self._rng = random.Random(seed)
        self._forward = (host, forward_port)
        self._vehicle_addr: tuple[str, int] | None = None
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((host, listen_port))
        self._client_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._client_side.bind((host, 0))
        self._outage_until = 0.0
        self._down_until = 0.0
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-proxy", daemon=True)

    def start(self) -> UdpProxy:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._vehicle_side.close()
        self._client_side.close()

    def __enter__(self) -> UdpProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def outage(self, duration: float) -> None:
        """Drop every datagram, both directions, for ``duration`` seconds from now."""
        self._outage_until = time.monotonic() + duration

    def hold_down(self, duration: float) -> None:
        """Keep every vehicle -> client datagram from now until ``duration`` seconds on,
        then deliver them in order: to the client the vehicle looks slow (a world still
        stepping on a loaded machine), while its setpoints still reach the vehicle."""
        self._down_until = time.monotonic() + duration

    def _admit(self, direction: str, data: bytes, now: float) -> None:
        if now < self._outage_until:
            self.stats.dropped_outage += 1
            return
        if self.transform is not None:
            data = self.transform(direction, data)
            if data is None:
                self.stats.dropped_transform += 1
                return
        if self.loss and self._rng.random() < self.loss:
            self.stats.dropped_loss += 1
            return
        delay = self._rng.uniform(0.0, self.jitter) if self.jitter else 0.0
        due = now + delay
        if direction == "down" and now < self._down_until:
            due = max(due, self._down_until)
        self._seq += 1
        heapq.heappush(self._queue, (due, self._seq, direction, data))

    def _deliver_due(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            try:
                if direction == "down":
                    self._client_side.sendto(data, self._forward)
                elif self._vehicle_addr is not None:
                    self._vehicle_side.sendto(data, self._vehicle_addr)
                else:
                    continue
            except OSError:
                continue  # the far end is gone for now; a UDP link just loses it
            self.stats.forwarded += 1
            self.stats.by_direction[direction] += 1

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._vehicle_side, selectors.EVENT_READ, "down")
        sel.register(self._client_side, selectors.EVENT_READ, "up")
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                timeout = 0.05
                if self._queue:
                    timeout = max(0.0, min(timeout, self._queue[0][0] - now))
                for key, _ in sel.select(timeout):
                    sock: socket.socket = key.fileobj  # type: ignore[assignment]
                    try:
                        data, addr = sock.recvfrom(65535)
                    except OSError:
                        continue
                    if key.data == "down":
                        self._vehicle_addr = addr
                    self._admit(key.data, data, time.monotonic())
                self._deliver_due(time.monotonic())
        finally:
            sel.close()
