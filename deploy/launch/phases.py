"""The time of each phase of a run, as `swarmpath run` prints it and result.json keeps it (`phases`,
docs/result-format.md): parse, world up, ready, converged, verify, pictures."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

PHASES = ("parse", "world up", "ready", "converged", "verify", "pictures")


@dataclass
class Phases:
    seconds: dict[str, float] = field(default_factory=dict)  # by phase; a phase the run had not: absent

    @contextlib.contextmanager
    def timed(self, phase: str) -> Iterator[None]:
        """The block's wall time, added to the phase's."""
        assert phase in PHASES, phase
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(phase, time.perf_counter() - t0)

    def add(self, phase: str, seconds: float) -> None:
        assert phase in PHASES, phase
        self.seconds[phase] = self.seconds.get(phase, 0.0) + max(0.0, seconds)

    def record(self) -> dict[str, float | None]:
        """result.json's `phases`: every phase's seconds by its key (`world_up`), null where it had none."""
        return {p.replace(" ", "_"): _rounded(self.seconds.get(p)) for p in PHASES}

    def line(self) -> str:
        """One line with every phase's time ("-" where the run had none)."""
        parts = (f"{p} {s:.2f} s" if (s := self.seconds.get(p)) is not None else f"{p} -" for p in PHASES)
        return "phases: " + ", ".join(parts)


def _rounded(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds, 3)
