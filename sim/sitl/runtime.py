"""The SITL main loop: physics, links, endpoints and pacing in one thread.

Pacing (simulated time vs wall time):

- ``speed`` = N: simulated time runs N x wall time (1.0 is real time);
  ``speed=None``: as fast as the CPU allows.
- lockstep: the world advances ``lockstep_dt`` simulated seconds each time every
  vehicle that is streaming setpoints has sent a new one, then sends telemetry
  (LOCAL_POSITION_NED and ATTITUDE_QUATERNION after every tick, so a commander that
  waits for fresh state never stalls). When no setpoint has arrived for
  ``lockstep_timeout`` wall seconds (before the commander starts streaming, or after
  it stops), the world runs at ``speed`` so takeoffs, timeouts and failsafes still
  happen.

The loop never blocks on the network: sockets are non-blocking and select() only
waits until the next physics step is due. Heartbeats also go out once per wall second
when simulated time stands still.
"""

from __future__ import annotations

import logging
import select
import time
from dataclasses import dataclass

from sim.sitl.link import UdpLink
from sim.sitl.obstacle_publisher import ObstaclePublisher
from sim.sitl.vehicle_endpoint import VehicleEndpoint

log = logging.getLogger(__name__)

MAX_STEPS_PER_ROUND = 24  # physics steps between two looks at the network


@dataclass
class Pacing:
    speed: float | None = 1.0
    lockstep: bool = False
    lockstep_dt: float = 0.02
    lockstep_timeout: float = 1.0

    def __post_init__(self) -> None:
        if self.speed is not None and not self.speed > 0.0:
            raise ValueError(
                f"speed must be > 0 (or None for as fast as possible), got {self.speed}"
            )
        if not self.lockstep_dt > 0.0:
            raise ValueError("lockstep_dt must be > 0")


class SitlRuntime:
    """Runs a World with one endpoint (and optionally one obstacle publisher) per vehicle."""

    def __init__(
        self,
        world,
        endpoints: list[VehicleEndpoint],
        publishers: list[ObstaclePublisher],
        pacing: Pacing,
    ) -> None:
        self.world = world
        self.endpoints = endpoints
        self.publishers = publishers
        self.pacing = pacing
        self._link_owner: dict[int, tuple[UdpLink, VehicleEndpoint]] = {}
        for ep in endpoints:
            for link in ep.links:
                self._link_owner[link.fileno()] = (link, ep)
        self._fds = list(self._link_owner)
        self._wall0 = time.perf_counter()
        self._sim0 = world.t
        self._lock_pending: set[int] = set()
        self._lock_last: dict[int, float] = {}
        self.stopped = False
        self.rounds = 0
        self.handler_errors = 0
        self.truth = None  # a sim.sitl.truth.TruthRecorder, updated every physics step

    # ------------------------------------------------------------ network
    def poll(self, timeout: float) -> None:
        """Wait at most ``timeout`` wall seconds for traffic, then dispatch all of it."""
        if timeout > 0.0:
            try:
                select.select(self._fds, [], [], timeout)
            except InterruptedError:
                pass
        t = self.world.t
        for link, ep in self._link_owner.values():
            for rx in link.receive():
                try:
                    tick = ep.handle(rx, t)
                    ep.flush_pending()
                except Exception:  # one bad message must never take the vehicle down
                    self.handler_errors += 1
                    log.exception("vehicle %d: error handling %s", ep.index, rx.msg.get_type())
                    continue
                if tick:
                    self._lock_pending.add(ep.index)
                    self._lock_last[ep.index] = time.perf_counter()

    # ------------------------------------------------------------ physics
    def _step(self, n: int) -> None:
        world = self.world
        truth = self.truth
        for _ in range(n):
            world.step(1)
            t = world.t
            for ep in self.endpoints:
                ep.update(t)
            if truth is not None:
                truth.update(t)

    def _telemetry(self, tick: bool = False) -> None:
        t = self.world.t
        for ep in self.endpoints:
            ep.stream(t)
            if tick:
                for link in ep.links[:1]:
                    ep.send(link, ep.build("LOCAL_POSITION_NED", link))
                    ep.send(link, ep.build("ATTITUDE_QUATERNION", link))
            ep.wall_heartbeat()
            ep.poll_services()
        for pub in self.publishers:
            pub.publish(t)

    def _free_steps(self) -> tuple[int, float]:
        """(steps to run now, wall seconds until the next one is due) when free running."""
        dt = self.world.dt
        speed = self.pacing.speed
        if speed is None:
            return MAX_STEPS_PER_ROUND, 0.0
        target = self._sim0 + (time.perf_counter() - self._wall0) * speed
        behind = target - self.world.t
        n = int(behind / dt + 1e-9)
        if n <= 0:
            return 0, (dt - behind) / speed
        if n > 10 * MAX_STEPS_PER_ROUND:
            # Too slow to keep up: drop the debt rather than race to catch up.
            self._wall0 = time.perf_counter()
            self._sim0 = self.world.t
            n = MAX_STEPS_PER_ROUND
        return min(n, MAX_STEPS_PER_ROUND), 0.0

    def _resync(self) -> None:
        self._wall0 = time.perf_counter()
        self._sim0 = self.world.t

    def round(self) -> None:
        """One pass: network, physics, telemetry."""
        self.rounds += 1
        p = self.pacing
        if p.lockstep:
            now = time.perf_counter()
            live = {i for i, w in self._lock_last.items() if now - w < p.lockstep_timeout}
            if live:
                if live <= self._lock_pending:
                    self._lock_pending.clear()
                    self._step(max(1, round(p.lockstep_dt / self.world.dt)))
                    self._telemetry(tick=True)
                    self._resync()
                    self.poll(0.0)
                else:
                    self._telemetry()
                    self.poll(0.002)
                return
        n, wait = self._free_steps()
        if n:
            self._step(n)
            self._telemetry()
            self.poll(0.0)
        else:
            self._telemetry()
            self.poll(min(wait, 0.01))

    def run(
        self, duration: float | None = None, wall_timeout: float | None = None, should_stop=None
    ) -> None:
        """Run until ``duration`` simulated seconds, ``wall_timeout``, or ``should_stop()``."""
        wall_end = None if wall_timeout is None else time.perf_counter() + wall_timeout
        self._resync()
        while not self.stopped:
            if duration is not None and self.world.t >= duration:
                break
            if wall_end is not None and time.perf_counter() > wall_end:
                log.info("wall timeout reached")
                break
            if should_stop is not None and should_stop():
                break
            self.round()

    def stats(self) -> dict:
        out = {
            "t": round(self.world.t, 4),
            "rounds": self.rounds,
            "handler_errors": self.handler_errors,
            "vehicles": [],
        }
        for ep in self.endpoints:
            d = ep.describe()
            d["links"] = {
                link.name: {
                    "datagrams": link.stats.datagrams,
                    "frames": link.stats.frames,
                    "bad_data": link.stats.bad_data,
                    "truncated": link.stats.truncated,
                    "rejected_signature": link.stats.rejected_signature,
                    "sent": link.stats.sent,
                    "signing": dict(link.signing.counters),
                }
                for link in ep.links
            }
            d["wrong_target"] = ep.stats.wrong_target
            d["commands"] = ep.stats.commands
            d["command_errors"] = ep.stats.command_errors
            out["vehicles"].append(d)
        return out

    def close(self) -> None:
        for ep in self.endpoints:
            for link in ep.links:
                link.close()
