"""Views into a MemorySwarm's batch spelled as the specification's (tests/test_memory_batch.py SpecSwarm):
the robots' planner states by id and the bus's latest messages, for tests that corrupt them.

nodes_of(swarm)[rid].seq and .fd read and set robot rid's state inside the batch; inbox_of(swarm) is the
latest message of each robot as its neighbours decode it (seq and round exact), by sender id, on the
lossless bus. Setting either makes the swarm run its next round rather than repeat the last.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, MutableMapping

import numpy as np

from agent.core.paper.columns import Messages
from agent.core.routes import Feasibility
from agent.core.types import StateMessage
from deploy.launch.memory.paper import MemorySwarm


def nodes_of(swarm: MemorySwarm) -> Mapping[int, NodeState]:
    """The robots' planner states by id."""
    return Nodes(swarm)


def inbox_of(swarm: MemorySwarm) -> MutableMapping[int, StateMessage]:
    """The latest message of each robot, as its neighbours decode it (seq and round exact)."""
    return Latest(swarm)


class NodeState:
    """One robot's planner state inside the batch, spelled as BellmanFordNode's (seq, fd)."""

    def __init__(self, swarm: MemorySwarm, rid: int) -> None:
        self._swarm, self.id = swarm, rid

    @property
    def seq(self) -> int:
        nodes = self._swarm.batch
        return int(nodes.seq[nodes.position(self.id)])

    @seq.setter
    def seq(self, value: int) -> None:
        nodes = self._swarm.batch
        nodes.seq[nodes.position(self.id)] = value
        self._swarm._fixed = False

    @property
    def fd(self) -> Feasibility | None:
        nodes = self._swarm.batch
        k = nodes.position(self.id)
        if not nodes.has_fd[k]:
            return None
        return Feasibility(int(nodes.fd_seq[k]), float(nodes.fd_cost[k]), int(nodes.fd_hops[k]))

    @fd.setter
    def fd(self, value: Feasibility | None) -> None:
        nodes = self._swarm.batch
        k = nodes.position(self.id)
        nodes.has_fd[k] = value is not None
        if value is not None:
            nodes.fd_seq[k], nodes.fd_cost[k], nodes.fd_hops[k] = value.seq, value.cost, value.hops
        self._swarm._fixed = False


class Nodes(Mapping[int, NodeState]):
    """The robots' planner states by id."""

    def __init__(self, swarm: MemorySwarm) -> None:
        self._swarm = swarm

    def __getitem__(self, rid: int) -> NodeState:
        self._swarm.batch.position(rid)
        return NodeState(self._swarm, rid)

    def __iter__(self) -> Iterator[int]:
        return iter(self._swarm.batch.ids.tolist())

    def __len__(self) -> int:
        return len(self._swarm.batch.ids)


class Latest(MutableMapping[int, StateMessage]):
    """The latest message of each robot as its receivers decode it, by sender id (the lossless bus)."""

    def __init__(self, swarm: MemorySwarm) -> None:
        self._swarm = swarm

    def _position(self, rid: int) -> int:
        swarm = self._swarm
        k = int(np.searchsorted(swarm.batch.ids, rid))
        if k == len(swarm.batch.ids) or swarm.batch.ids[k] != rid or not swarm._has_said[k]:
            raise KeyError(rid)
        return k

    def __getitem__(self, rid: int) -> StateMessage:
        return self._swarm._said.message(self._position(rid), self._swarm.round)

    def __setitem__(self, rid: int, msg: StateMessage) -> None:
        swarm = self._swarm
        k = swarm.batch.position(rid)
        one, _ = Messages.of([msg])  # as given, like a message put straight into a receiver's inbox
        swarm._said.put(np.array([k]), one)
        swarm._has_said[k] = True
        swarm._fixed = False

    def __delitem__(self, rid: int) -> None:
        self._swarm._has_said[self._position(rid)] = False
        self._swarm._fixed = False

    def __iter__(self) -> Iterator[int]:
        swarm = self._swarm
        return iter(swarm.batch.ids[swarm._has_said].tolist())

    def __len__(self) -> int:
        return int(np.count_nonzero(self._swarm._has_said))
