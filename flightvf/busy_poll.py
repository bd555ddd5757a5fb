"""Bounded busy-polling before a blocking wait: the lockstep's hand-overs.

In a lockstep flight the simulator and the commander hand the turn to each other over
loopback UDP ~25 x a vehicle second. A process that blocks in ``select`` is woken by
the peer's ``sendto``; on a VM whose idle vCPU halts, that wake-up cost ~120 us a
hand-over (the peer's send to our ``select`` returning), and the woken process then
runs on cold caches. A process that polls the socket without blocking for the short
time the peer usually needs sees the datagram as soon as it lands, and its peer's
``sendto`` wakes no one.

Spinning burns a core, so it must never run where the cores are contended:

- ``mode = "auto"`` spins only with at least two CPUs to run on
  (``os.sched_getaffinity``): on one core the spinner would take the CPU the peer
  needs to answer;
- every poll is followed by ``sched_yield``: a task waiting for this core (the peer
  itself, when both share one) runs at once, not at the end of the spinner's slice;
- a spin that was descheduled (its wall time exceeds its CPU time by more than
  ``PREEMPTED_FRACTION`` of it) means another task wanted the core: waits block at
  once for a pause that doubles with each such spin (``MIN_BACKOFF_S`` to
  ``MAX_BACKOFF_S`` of wall time, so at most one spin a ``MAX_BACKOFF_S`` under
  lasting contention, and the spin is back within that once it ends) and halves after
  each ``CLEAN_RUN`` clean spins in a row;
- spins that rarely see data in time (the peer's turn-around longer than the bound)
  back off the same way, judged on a moving hit rate.

``mode = "off"`` never spins; ``"on"`` spins with one CPU too (it still backs off).
"""

from __future__ import annotations

import os
import select
import time
from dataclasses import dataclass

__all__ = ["MODES", "BusyPoll", "BusyPollStats", "cpus_available", "default_mode"]

MODES = ("auto", "on", "off")
ENV = "FLIGHTVF_BUSY_POLL"  # the default mode of both processes' CLI flags
DEFAULT_BOUND_S = 0.002  # about a lockstep turn-around of either side, scans included
PREEMPTED_FRACTION = 0.25  # of a spin's wall time spent off the CPU: the core is wanted
PREEMPTED_MIN_S = 100e-6  # below this, off-CPU time is the clocks' noise
MIN_BACKOFF_S = 0.05  # wall s of blocking at once after a bad spin ...
MAX_BACKOFF_S = 1.0  # ... doubling to this after repeated ones
CLEAN_RUN = 32  # clean spins in a row before the back-off halves
HIT_RATE_MIN = 0.25  # a moving hit rate below this: the spins are not worth their CPU
HIT_RATE_GAIN = 1.0 / 16.0


def cpus_available() -> int:
    """CPUs this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def default_mode() -> str:
    """``FLIGHTVF_BUSY_POLL`` if it names a mode, else ``"auto"``."""
    mode = os.environ.get(ENV, "auto")
    return mode if mode in MODES else "auto"


@dataclass
class BusyPollStats:
    spins: int = 0  # waits that spun
    hits: int = 0  # of them, data came within the bound
    preempted: int = 0  # of them, descheduled while spinning
    skipped: int = 0  # waits that blocked at once while backing off
    spin_s: float = 0.0  # wall seconds spent spinning

    def as_dict(self) -> dict:
        return {
            "spins": self.spins,
            "hits": self.hits,
            "preempted": self.preempted,
            "skipped": self.skipped,
            "spin_s": round(self.spin_s, 4),
        }


class BusyPoll:
    """Spins on ``poll(0)`` over a set of file descriptors, up to a deadline.

    ``wait(until)`` returns True when a descriptor became readable before
    ``time.perf_counter()`` reached ``until`` (then no blocking wait is needed), False
    when it did not, is switched off or backs off (then the caller blocks as before).
    """

    def __init__(self, fds=(), mode: str = "auto", bound: float = DEFAULT_BOUND_S) -> None:
        if mode not in MODES:
            raise ValueError(f"busy-poll mode must be one of {', '.join(MODES)}, got {mode!r}")
        if not bound >= 0.0:
            raise ValueError(f"busy-poll bound must be >= 0 s, got {bound!r}")
        self.mode = mode
        self.bound = float(bound)
        self.enabled = bound > 0.0 and (mode == "on" or (mode == "auto" and cpus_available() >= 2))
        self.stats = BusyPollStats()
        self._poll = select.poll()
        self._fds: set[int] = set()
        self._resume = 0.0  # perf_counter s: waits before this block at once
        self._backoff = 0.0  # the pause the next bad spin doubles (s)
        self._clean = 0
        self._hit_rate = 1.0
        for fd in fds:
            self.register(fd)

    def register(self, fd: int) -> None:
        if fd not in self._fds:
            self._poll.register(fd, select.POLLIN)
            self._fds.add(fd)

    def _bad_spin(self) -> None:
        self._backoff = min(max(2.0 * self._backoff, MIN_BACKOFF_S), MAX_BACKOFF_S)
        self._resume = time.perf_counter() + self._backoff
        self._clean = 0

    def wait(self, until: float) -> bool:
        """Spin until a descriptor is readable (True) or ``until`` (perf_counter s)."""
        if not self.enabled or not self._fds:
            return False
        t0 = time.perf_counter()
        if t0 >= until:
            return False  # not a wait that would spin: not counted as skipped either
        if t0 < self._resume:
            self.stats.skipped += 1
            return False
        c0 = time.thread_time()
        poll, clock, yield_cpu = self._poll.poll, time.perf_counter, os.sched_yield
        hit = False
        t = t0
        while t < until:
            if poll(0):
                hit = True
                break
            yield_cpu()
            t = clock()
        wall = clock() - t0
        off = wall - (time.thread_time() - c0)
        st = self.stats
        st.spins += 1
        st.spin_s += wall
        st.hits += hit
        self._hit_rate += HIT_RATE_GAIN * (float(hit) - self._hit_rate)
        if off > PREEMPTED_MIN_S and off > PREEMPTED_FRACTION * wall:
            st.preempted += 1
            self._bad_spin()
        elif self._hit_rate < HIT_RATE_MIN:
            self._hit_rate = HIT_RATE_MIN  # judged again after the pause, not locked out
            self._bad_spin()
        elif hit and self._backoff:
            self._clean += 1
            if self._clean >= CLEAN_RUN:
                self._backoff = 0.0 if self._backoff <= MIN_BACKOFF_S else self._backoff / 2
                self._clean = 0
        return hit
