"""Every Zenoh key expression swarmpath uses, built in one place (docs/protocol.md describes them).

All keys live under `swarmpath/<swarm>/`, so several swarms can share one router. Robot ids are decimal.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterable

ROOT = "swarmpath"
_SWARM_NAME = re.compile(r"[A-Za-z0-9_-]+")
DEFAULT_SWARM = "default"


def swarm_name(text: str) -> str:
    """A valid swarm name, or ValueError naming the rule (argparse turns it into a usage error)."""
    if not _SWARM_NAME.fullmatch(text):
        raise ValueError(f"swarm name must match [A-Za-z0-9_-]+, got {text!r}")
    return text


def add_swarm_arg(parser: argparse.ArgumentParser) -> None:
    """--swarm, as every command that talks to a swarm takes it."""

    def checked(text: str) -> str:
        try:
            return swarm_name(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument(
        "--swarm", type=checked, default=DEFAULT_SWARM, help="swarm name, the key prefix swarmpath/<swarm>/"
    )


class Keys:
    """The key expressions of one swarm."""

    def __init__(self, swarm: str = DEFAULT_SWARM) -> None:
        self.swarm = swarm_name(swarm)
        self.base = f"{ROOT}/{swarm}"

    @property
    def all(self) -> str:
        """Every key of the swarm (what the monitor reads, and the routers' access control grants)."""
        return f"{self.base}/**"

    # --- written by agents ---------------------------------------------------------------------------
    def state(self, rid: int) -> str:
        """The per-round state message (agent/core/paper/wire.py, <= 24 bytes)."""
        return f"{self.base}/state/{rid}"

    @property
    def state_all(self) -> str:
        return f"{self.base}/state/*"

    def report(self, rid: int) -> str:
        """The agent's report for observers (msgpack map)."""
        return f"{self.base}/report/{rid}"

    def alive(self, rid: int) -> str:
        """Liveliness token of a running agent alone in its process."""
        return f"{self.base}/alive/{rid}"

    def gone(self, rid: int) -> str:
        """Liveliness token of a robot that its packed process no longer runs (killed): the process's
        robots live by its batch token, all but these."""
        return f"{self.base}/gone/{rid}"

    @property
    def gone_all(self) -> str:
        return f"{self.base}/gone/*"

    def batch(self, lo: int, hi: int) -> str:
        """One packed agent process's states of robots lo..hi in one sample (and its liveliness token,
        which tells the other processes where those robots' states travel, and that they are alive)."""
        return f"{self.base}/batch/{lo}-{hi}"

    @property
    def batch_all(self) -> str:
        return f"{self.base}/batch/*"

    def report_batch(self, lo: int, hi: int) -> str:
        """One packed agent process's reports of robots lo..hi in one sample."""
        return f"{self.base}/reports/{lo}-{hi}"

    def warm(self, lo: int, hi: int) -> str:
        """Where a packed process puts a few large payloads before it asks for its readings, which
        nobody hears: a Zenoh session's first large puts through a router stall (docs/protocol.md,
        "Warming the link"), and without them its first two rounds did."""
        return f"{self.base}/warm/{lo}-{hi}"

    @property
    def report_batch_all(self) -> str:
        return f"{self.base}/reports/*"

    @property
    def report_all(self) -> str:
        return f"{self.base}/report/*"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/alive/*"

    # --- served by the world service -----------------------------------------------------------------
    @property
    def world_all(self) -> str:
        """Everything the world service serves or publishes."""
        return f"{self.base}/world/**"

    def sense(self, rid: int) -> str:
        """Queryable and push channel of robot rid's sensor reading, in its own frame."""
        return f"{self.base}/world/sense/{rid}"

    @property
    def sense_all(self) -> str:
        return f"{self.base}/world/sense/*"

    def sense_bulk(self, lo: int, hi: int) -> str:
        """Queryable and push channel of the readings of robots lo..hi (lo <= hi) in one payload: one
        per run of consecutive ids a packed process hosts (id_spans)."""
        return f"{self.base}/world/sense_bulk/{lo}-{hi}"

    @property
    def sense_bulk_all(self) -> str:
        return f"{self.base}/world/sense_bulk/*"

    def sense_versions(self, lo: int, hi: int) -> str:
        """Queryable: the world version of each reading of robots lo..hi (lo <= hi), what an agent
        checks its readings against now and then (a push the network lost is asked for then)."""
        return f"{self.base}/world/sense_versions/{lo}-{hi}"

    @property
    def sense_versions_all(self) -> str:
        return f"{self.base}/world/sense_versions/*"

    @property
    def world_alive(self) -> str:
        """Liveliness token of the world service, declared once every queryable is: what agents,
        monitors and tools wait on before they ask the world anything."""
        return f"{self.base}/world/alive"

    @property
    def mission(self) -> str:
        return f"{self.base}/world/mission"

    @property
    def truth(self) -> str:
        """Ground truth: for observers (the monitor) only, never for agents."""
        return f"{self.base}/world/truth"

    @property
    def start(self) -> str:
        """Queryable and push channel of the swarm's run state (started or not)."""
        return f"{self.base}/world/start"

    @property
    def events(self) -> str:
        """The world publishes here after every change (door, robot added or removed, start)."""
        return f"{self.base}/world/events"

    def admin(self, op: str) -> str:
        """World administration requests: start, door, add, remove, loss, fired."""
        return f"{self.base}/world/admin/{op}"

    @property
    def admin_all(self) -> str:
        return f"{self.base}/world/admin/*"

    # --- a robot's motion: its actuator's requests, which the world alone serves (docs/transport.md) ---
    def actuator(self, rid: int) -> str:
        """Robot rid's goal pose in its own frame (agent/zenoh/actuator.py); the world service moves it."""
        return f"{self.base}/actuator/{rid}"

    @property
    def actuator_all(self) -> str:
        return f"{self.base}/actuator/*"

    # --- fault-injection hook ------------------------------------------------------------------------
    def control(self, rid: int) -> str:
        """Per-agent control: message loss, extra delay, stop (docs/protocol.md)."""
        return f"{self.base}/control/{rid}"

    @property
    def control_all(self) -> str:
        """Every robot's control key, and any operator command below control/."""
        return f"{self.base}/control/**"


def robot_id(key: str) -> int:
    """The robot id at the end of a per-robot key such as swarmpath/s/state/12."""
    tail = key.rsplit("/", 1)[-1]
    if not tail.isdigit():
        raise ValueError(f"no robot id at the end of {key!r}")
    return int(tail)


def id_span(key: str) -> tuple[int, int]:
    """(lo, hi), lo <= hi, at the end of a key such as swarmpath/s/world/sense_bulk/10-19."""
    lo, sep, hi = key.rsplit("/", 1)[-1].partition("-")
    if not (sep and lo.isdigit() and hi.isdigit()) or int(hi) < int(lo):
        raise ValueError(f"no robot id range at the end of {key!r}")
    return int(lo), int(hi)


def batch_range(key: str) -> tuple[int, int]:
    """(lo, hi) at the end of a batch key such as swarmpath/s/batch/10-19 (a batch has lo < hi)."""
    lo, hi = id_span(key)
    if hi == lo:
        raise ValueError(f"no robot id range at the end of {key!r}")
    return lo, hi


def id_spans(ids: Iterable[int]) -> list[tuple[int, int]]:
    """The runs of consecutive ids, as (lo, hi), a robot between gaps a run of its own."""
    spans: list[tuple[int, int]] = []
    for rid in sorted(set(ids)):
        if spans and spans[-1][1] == rid - 1:
            spans[-1] = (spans[-1][0], rid)
        else:
            spans.append((rid, rid))
    return spans


def batch_runs(ids: Iterable[int]) -> list[tuple[int, int]]:
    """The runs of two or more consecutive ids, as (lo, hi): what a process hosting `ids` batches.
    A robot alone (in its process, or between gaps) keeps its own state key."""
    return [(lo, hi) for lo, hi in id_spans(ids) if hi > lo]
