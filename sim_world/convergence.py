"""When a swarm counts as settled: the one judge of the lock-step runner, the asyncio runner, the
monitor and the observer.

The rule is the paper's quiet period: a robot is quiet once it has run `quiet` rounds past the last
round in which any robot's cost or next hop changed (QUIET_ROUNDS by default), and the swarm is
settled when every live robot is quiet. Observers add what they cannot take for granted: every live
robot has reported, on its current reading, and rounds are counted per connected group of robots
(a robot that arrived alone, or a group cut off from the rest, keeps its own round numbers).

A model that judges its tree itself (its Truth's judge, sim_world/reference/truth.py) adds its judge; the others are judged on result.json against their reference (sim_world/outputs.py verify).

Pure functions over the reports an observer holds: no I/O, no clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Protocol

import numpy as np
import numpy.typing as npt

from agent.protocol.messages import QUIET_ROUNDS

__all__ = [
    "QUIET_ROUNDS",
    "Baseline",
    "Progress",
    "blockers",
    "converged",
    "converged_columns",
    "quiet",
    "settled",
]


class Progress(Protocol):
    """What the judge reads of a robot's report (agent.protocol.messages.Report has it)."""

    @property
    def round(self) -> int: ...

    @property
    def changed(self) -> int: ...  # the round in which its cost or next hop last changed

    @property
    def sense_version(self) -> int | None: ...  # the reading's world version (None: not from a world)


def quiet(round_: int, last_change: int, rounds: int = QUIET_ROUNDS) -> bool:
    """Has a robot at round `round_` run `rounds` rounds past the swarm's last change?"""
    return round_ >= last_change + rounds


def settled(
    reports: Mapping[int, Progress], live: Iterable[int], rounds: int = QUIET_ROUNDS
) -> tuple[bool, int]:
    """(every live robot reported and is quiet past the last change of any of them, that last change);
    the last change is 0 while a live robot has not reported. One group, no reading versions: for a
    runner that holds the world itself."""
    live = list(live)
    if not live or any(i not in reports for i in live):
        return False, 0
    last = max(reports[i].changed for i in live)
    return all(quiet(reports[i].round, last, rounds) for i in live), last


def converged(
    reports: Mapping[int, Progress],
    groups: Sequence[Sequence[int]],
    sense_versions: Mapping[int, int],
    *,
    since: int = 0,
    rounds: int = QUIET_ROUNDS,
) -> bool:
    """The observer's judge: `groups` are the connected groups of live robots. Per group: every robot
    has reported, is quiet past the group's last change, and its report used the reading of the
    world's current version (`sense_versions`, per robot) when it names one. `since` is a round
    before which nothing counts (an event fired then); it applies to a group only once one of its
    robots has reached it, since a group with its own, lower round numbers never would."""
    if not groups:
        return False
    for group in groups:
        reps = [reports.get(i) for i in group]
        present = [r for r in reps if r is not None]
        if len(present) < len(reps):
            return False
        last = max(r.changed for r in present)
        if max(r.round for r in present) >= since:
            last = max(last, since)
        for i, rep in zip(group, present, strict=True):
            if not quiet(rep.round, last, rounds):
                return False
            if rep.sense_version is not None and rep.sense_version != sense_versions.get(i):
                return False
    return True


def converged_columns(
    present: npt.NDArray[np.bool_],
    rounds_: npt.NDArray[np.int64],
    changed: npt.NDArray[np.int64],
    sense_version: npt.NDArray[np.int64],
    expected: npt.NDArray[np.int64],
    sizes: Sequence[int],
    *,
    since: int = 0,
    rounds: int = QUIET_ROUNDS,
) -> bool:
    """converged() over columns: the robots of the groups one group after another (`sizes[k]` robots
    in group k), whether each has a report, its report's round, changed and sense_version (-1 for
    None; the others are naturals), and the world's version of its reading (-2 where it has none)."""
    if not len(sizes) or not present.all():
        return False
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64)
    last = np.maximum.reduceat(changed, starts)
    top = np.maximum.reduceat(rounds_, starts)
    last = np.where(top >= since, np.maximum(last, since), last)
    if not (rounds_ >= np.repeat(last, sizes) + rounds).all():
        return False
    return bool(((sense_version < 0) | (sense_version == expected)).all())


def blockers(
    reports: Mapping[int, Progress],
    live: Sequence[int],
    sense_versions: Mapping[int, int],
    *,
    since: int = 0,
    rounds: int = QUIET_ROUNDS,
) -> list[str]:
    """Why the swarm is not converged, robot by robot (for the log of a run that gave up). Counted
    against the last change anywhere, not per group: a coarser reading, enough to name who lags."""
    last = max(max((reports[i].changed for i in live if i in reports), default=0), since)
    out = []
    for i in live:
        rep = reports.get(i)
        if rep is None:
            out.append(f"robot {i}: no report")
        elif not quiet(rep.round, last, rounds):
            out.append(f"robot {i}: round {rep.round} < {last} + {rounds}")
        elif rep.sense_version is not None and rep.sense_version != sense_versions.get(i):
            out.append(f"robot {i}: reading version {rep.sense_version}, world {sense_versions.get(i)}")
    return out


class Baseline:
    """For an observer that joins a running swarm and waits for a given number of live robots: per
    live robot, its round when that count was reached, or when its first report came after. The
    swarm counts as settled only once every one of them has run 2 * `rounds` rounds past it.

    A robot without a report then must not count as quiet on its first one: right after a partition
    heals, that report can still show the state from before (a robot's node comes only in its full
    reports, at least every 8 rounds), and 24 robots were once taken as settled on cost None that way.
    """

    def __init__(self, alive: int, rounds: int = QUIET_ROUNDS) -> None:
        self.alive = alive
        self.rounds = rounds
        self.start: dict[int, int | None] | None = None  # None: the count is not `alive`

    def update(self, live: Sequence[int], reports: Mapping[int, Progress]) -> None:
        """Take a new look at the swarm: who is live now, and the latest reports."""
        if len(live) != self.alive:
            self.start = None
        elif self.start is None or set(self.start) != set(live):
            self.start = {i: (reports[i].round if i in reports else None) for i in live}
        else:
            for i, r0 in self.start.items():
                if r0 is None and i in reports:
                    self.start[i] = reports[i].round

    def passed(self, reports: Mapping[int, Progress]) -> bool:
        """Has every robot of the count run 2 * rounds rounds past its baseline?"""
        return self.start is not None and all(
            r0 is not None and reports[i].round >= r0 + 2 * self.rounds for i, r0 in self.start.items()
        )
