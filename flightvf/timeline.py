"""A wall-clock timeline of one process's lockstep ticks (``bench/bench_lockstep.py
--timeline``): when each tick's input arrived, when its output went out, when the
process was free again.

Off unless the environment variable ``FLIGHTVF_TIMELINE`` names a directory: then
:meth:`Timeline.from_env` returns a recorder and :meth:`Timeline.write` puts
``<dir>/<name>-<pid>.json`` there (event name -> list of ``time.perf_counter_ns()``
stamps). Off, the owner holds None and each mark is one ``is not None`` test.

``perf_counter_ns`` is CLOCK_MONOTONIC on Linux: the simulator's and the commander's
stamps are on one clock, so the two timelines merge into the critical path of a tick
(the bench's ``critical_path``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

ENV = "FLIGHTVF_TIMELINE"


class Timeline:
    """Event stamps (ns, ``time.perf_counter_ns``) of one process, by event name."""

    def __init__(self, directory: str | os.PathLike, name: str) -> None:
        self.path = Path(directory) / f"{name}-{os.getpid()}.json"
        self.events: dict[str, list[int]] = {}

    @classmethod
    def from_env(cls, name: str) -> Timeline | None:
        """A recorder when ``FLIGHTVF_TIMELINE`` is set, else None."""
        directory = os.environ.get(ENV)
        return cls(directory, name) if directory else None

    def mark(self, event: str, t_ns: int | None = None) -> None:
        """Stamp ``event`` now (or at ``t_ns``, a ``perf_counter_ns`` taken earlier)."""
        stamp = time.perf_counter_ns() if t_ns is None else int(t_ns)
        self.events.setdefault(event, []).append(stamp)

    def write(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text(json.dumps(self.events))
        return self.path
