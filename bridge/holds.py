"""Holds: why and when the commander commands zero velocity instead of the field.

A hold has a kind (``state``, ``obstacles``, ``field``, ``clock``, ``position``, ...),
the sentence said when it starts, and its start and end on the vehicle clock. While
one kind holds, the same kind again changes nothing; another kind ends the current
hold quietly and starts its own (each is counted once).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Hold:
    kind: str
    reason: str
    t_start: float
    t_end: float | None = None

    @property
    def duration(self) -> float:
        return 0.0 if self.t_end is None else max(self.t_end - self.t_start, 0.0)


@dataclass
class HoldTracker:
    """The current hold (if any), every hold so far, counts by kind."""

    say: Callable[[str], None] = print
    current: Hold | None = None
    history: list[Hold] = field(default_factory=list)
    by_kind: Counter = field(default_factory=Counter)

    @property
    def reason(self) -> str | None:
        return self.current.reason if self.current is not None else None

    @property
    def kind(self) -> str | None:
        return self.current.kind if self.current is not None else None

    @property
    def count(self) -> int:
        return len(self.history)

    @property
    def total_s(self) -> float:
        return sum(h.duration for h in self.history)

    def start(self, kind: str, reason: str, t: float) -> bool:
        """Hold for ``reason``; True if this started a hold (said), False if it goes on."""
        if self.current is not None and self.current.kind == kind:
            return False
        if self.current is not None:
            self.end(t, quiet=True)
        self.current = Hold(kind, reason, t)
        self.history.append(self.current)
        self.by_kind[kind] += 1
        self.say(f"HOLD: {reason}")
        return True

    def end(self, t: float, quiet: bool = False) -> float | None:
        """End the current hold at vehicle time ``t``; its duration (None if none)."""
        h = self.current
        if h is None:
            return None
        h.t_end = max(t, h.t_start)
        self.current = None
        if not quiet:
            self.say(f"RESUME after {h.duration:.2f} s of hold ({h.reason})")
        return h.duration

    def summary(self) -> dict:
        return {
            "holds": self.count,
            "hold_s": self.total_s,
            "holds_by_kind": dict(self.by_kind),
        }
