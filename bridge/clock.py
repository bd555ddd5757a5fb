"""The vehicle's clock (seconds since its boot), extrapolated between timestamped messages."""

from __future__ import annotations

import collections
import math
import time

from bridge.wire import LinkError

RESTART_JUMP_S = 1.0  # a jump back larger than this is a restart of the vehicle clock
# Our extrapolation ran this far ahead of a fresh timestamp: the vehicle clock stood
# still (a lockstep simulator waiting for our setpoint while we paused), so the clock
# steps back to the vehicle's time rather than holding a time that never came. Below it
# (about one lockstep period of overshoot, every tick) the clock only holds (monotonic).
OVERSHOOT_RESET_S = 0.25


class VehicleClock:
    """The vehicle's time (seconds since its boot) extrapolated between timestamped messages.

    The rate of vehicle time per wall second is estimated over a sliding window,
    so a simulator at N x real time is followed; a backward jump (reboot,
    simulator restart) resets the estimate and is counted in :attr:`restarts`
    (with :attr:`restart_wall`, the wall time of the newest), so that the
    commander can hold until it has re-synchronised.

    :meth:`now` never runs backwards for the small overshoot of every lockstep tick: a
    lockstep simulator waits for our setpoints, so the extrapolation overshoots the next
    timestamp it sends; the clock then stays at the value it already gave out until the
    vehicle's time catches up. Two things move it back: a restart of the vehicle clock
    (> 1 s back), and a fresh timestamp more than ``OVERSHOOT_RESET_S`` behind the time
    we gave out (counted in :attr:`overshoots`): then the vehicle's clock stood still
    while we did not look (a strict lockstep simulator waits for a paused commander), and
    holding the extrapolated time would fly the field on obstacles predicted seconds
    ahead and a state that looks seconds old until the vehicle catches up.
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self._samples: collections.deque[tuple[float, float]] = collections.deque()
        self._window = window_s
        self.rate = 1.0
        self.t_last: float | None = None
        self.wall_last: float | None = None
        self._given = -math.inf  # the latest time :meth:`now` returned (monotonic floor)
        self.restarts = 0
        self.restart_wall: float | None = None
        self.restart_from: float | None = None  # vehicle time before the newest restart
        self.overshoots = 0  # times the clock stepped back to a vehicle that stood still
        self.overshoot_max = 0.0  # the largest such step [vehicle s]

    def observe(self, t_vehicle: float, wall: float | None = None) -> bool:
        """Take one timestamp; True when it restarted the clock (a jump back > 1 s)."""
        wall = time.monotonic() if wall is None else wall
        restarted = False
        if self.t_last is not None and t_vehicle < self.t_last - RESTART_JUMP_S:
            self.restart_from = max(self.t_last, self._given)
            self._samples.clear()
            self.rate = 1.0
            self.t_last = None
            self._given = -math.inf
            self.restarts += 1
            self.restart_wall = wall
            restarted = True
        if self.t_last is not None and t_vehicle < self.t_last:
            return False  # late duplicate / reordered packet: keep the newest
        self._samples.append((wall, t_vehicle))
        while len(self._samples) > 2 and wall - self._samples[0][0] > self._window:
            self._samples.popleft()
        w0, t0 = self._samples[0]
        if wall - w0 > 0.1 and t_vehicle > t0:
            self.rate = min(max((t_vehicle - t0) / (wall - w0), 1e-3), 1e4)
        self.t_last, self.wall_last = t_vehicle, wall
        ahead = self._given - t_vehicle
        if ahead > OVERSHOOT_RESET_S:
            self.overshoots += 1
            self.overshoot_max = max(self.overshoot_max, ahead)
            self._given = t_vehicle
        return restarted

    @property
    def valid(self) -> bool:
        return self.t_last is not None

    def now(self, wall: float | None = None) -> float:
        """Vehicle time now; raises LinkError before the first timestamp."""
        if self.t_last is None or self.wall_last is None:
            raise LinkError("no timestamped message from the vehicle yet")
        wall = time.monotonic() if wall is None else wall
        t = self.t_last + self.rate * max(wall - self.wall_last, 0.0)
        if t < self._given:
            return self._given
        self._given = t
        return t

    def wall_for(self, dt_vehicle: float) -> float:
        """Wall seconds that ``dt_vehicle`` of vehicle time takes at the current rate."""
        return dt_vehicle / self.rate
