"""A wall-clock timeline of one process's lockstep ticks (``bench/bench_lockstep.py
--timeline``): when each tick's input arrived, when its output went out, when the
process was free again, and what else happened in between (a scan sent or decoded, a
log flush, a cyclic garbage collection).

Off unless the environment variable ``FLIGHTVF_TIMELINE`` names a directory: then
:meth:`Timeline.from_env` returns a recorder and :meth:`Timeline.write` puts
``<dir>/<name>-<pid>.json`` there (event name -> list of ``time.perf_counter_ns()``
stamps; ``cpu:<event>`` -> the process's CPU time, ``time.process_time_ns()``, when
each of those stamps was taken). Off, the owner holds None and each mark is one
``is not None`` test; no gc callback is installed.

``perf_counter_ns`` is CLOCK_MONOTONIC on Linux: the simulator's and the commander's
stamps are on one clock, so the two timelines merge into the critical path of a tick
(the bench's ``critical_path``). The CPU stamps tell work from preemption: wall time
between two marks that is not CPU time was spent off the CPU.
"""

from __future__ import annotations

import gc
import json
import os
import time
from pathlib import Path

ENV = "FLIGHTVF_TIMELINE"
CPU_PREFIX = "cpu:"


class Timeline:
    """Event stamps (ns, ``time.perf_counter_ns``) of one process, by event name, with
    the process CPU time at each; ``gc<generation>_start`` / ``gc<generation>_stop``
    mark the interpreter's cyclic collections (``gc.callbacks``)."""

    def __init__(self, directory: str | os.PathLike, name: str, watch_gc: bool = True) -> None:
        self.path = Path(directory) / f"{name}-{os.getpid()}.json"
        self.events: dict[str, list[int]] = {}
        self.cpu: dict[str, list[int]] = {}
        self._gc_watched = watch_gc
        if watch_gc:
            gc.callbacks.append(self._on_gc)

    @classmethod
    def from_env(cls, name: str) -> Timeline | None:
        """A recorder when ``FLIGHTVF_TIMELINE`` is set, else None."""
        directory = os.environ.get(ENV)
        return cls(directory, name) if directory else None

    def mark(self, event: str, t_ns: int | None = None) -> None:
        """Stamp ``event`` now (or at ``t_ns``, a ``perf_counter_ns`` taken earlier)."""
        cpu = time.process_time_ns()
        stamp = time.perf_counter_ns() if t_ns is None else int(t_ns)
        self.events.setdefault(event, []).append(stamp)
        self.cpu.setdefault(event, []).append(cpu)

    def _on_gc(self, phase: str, info: dict) -> None:
        self.mark(f"gc{info.get('generation', 0)}_{phase}")

    def close(self) -> None:
        """Stop watching the collector (the recorder keeps its stamps)."""
        if self._gc_watched:
            self._gc_watched = False
            try:
                gc.callbacks.remove(self._on_gc)
            except ValueError:
                pass

    def write(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = dict(self.events)
        data.update({CPU_PREFIX + k: v for k, v in self.cpu.items()})
        self.path.write_text(json.dumps(data))
        return self.path
