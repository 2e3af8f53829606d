"""Values that cross the sans-IO boundary: what sensors give, what a node says, what it is told.

Every angle is in radians and every length in metres. Angles that describe a robot's surroundings are
in that robot's own frame (x-axis = its heading); nothing here carries a global coordinate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from agent.core.routes import Rule


class SafetyClass(str, Enum):
    """Configuration-space class of a robot's location (paper 3.1, docs/reading-notes.md note 1)."""

    S = "S"  # the object rotates freely
    SM = "SM"  # the object fits only in limited orientations
    U = "U"  # the object collides in any orientation


class Metric(str, Enum):
    EUCLIDEAN = "euclidean"  # d(u, v) = range to the neighbour [m]
    HOPS = "hops"  # d(u, v) = 1 per hop, as in the r-one experiments


@dataclass(frozen=True)
class ObjectSpec:
    """The payload's bounding box (paper Fig. 2)."""

    length: float  # [m] along the object's local x-axis
    width: float  # [m]

    @property
    def min_dim(self) -> float:  # [m]
        return self.width

    @property
    def max_dim(self) -> float:  # [m] the largest extent while rotating about the centre
        return math.hypot(self.length, self.width)


@dataclass(frozen=True)
class CostParams:
    """Constants of the edge cost, eq. (2) and Table 1."""

    alpha: float = 1.0  # minor translation control multiplier
    force: float = 1.0  # F: scales distance to translation work
    torque: float = 0.0  # tau: scales rotation angle to rotation work
    metric: Metric = Metric.EUCLIDEAN
    model: str = "paper"  # what the tree plans over: a registered cost model (agent/core/models.py)


@dataclass(frozen=True)
class Mission:
    """What every robot is told before it starts: the object, the cost model, which robot is the goal,
    and the Bellman-Ford rule its node follows (the feasibility condition, or the paper's plain rule:
    docs/reading-notes.md, note 13)."""

    obj: ObjectSpec
    cost: CostParams
    goal: int
    rule: Rule = Rule.FEASIBLE
    # a robot keeps its next hop at least this many rounds while it still offers a feasible route (the
    # paper's "every three rounds": reading note 11); 1: it takes the best every round
    next_hop_every: int = 1


class NeighborObs(NamedTuple):
    """One line-of-sight neighbour as the robot's sensors see it. A NamedTuple rather than a frozen
    dataclass: the world builds one per link for every robot's reading (millions at 100,000 robots), and
    a tuple builds several times faster."""

    id: int
    range: float  # [m]
    bearing: float  # [rad] direction to the neighbour in the observer's frame
    rel_heading: float  # [rad] neighbour's heading minus the observer's heading


# A beam's noise is Gaussian truncated at this many sigma: a plan's margin for noise (a bounded sensor
# error, as a real scanner's datasheet gives one) is then a bound, not a likelihood.
SCAN_NOISE_SIGMAS = 3.0


@dataclass(frozen=True)
class SensorReading:
    """One round's sensing, entirely in the robot's own frame."""

    neighbors: tuple[NeighborObs, ...]
    obstacle_range: float  # [m] d_min: distance to the nearest obstacle point (walls, closed doors included)
    obstacle_bearing: float  # [rad] direction to that point
    # The range scan (empty without one): beam k looks along bearing 2*pi*k/len(scan) and reads the
    # distance [m] to the first obstacle point on it, or scan_range where it saw nothing within that.
    scan: tuple[float, ...] = ()
    scan_range: float = 0.0  # [m] R, the scan's maximum range (0.0 without a scan)
    scan_noise: float = 0.0  # [m] sigma of the Gaussian noise on the beams that hit (SCAN_NOISE_SIGMAS)
    # The carried object, when one is near (agent/core/makeway.py reads it); None otherwise.
    carried: ObjectNotice | None = None


class ObjectNotice(NamedTuple):
    """The carried object as the world (or the carrier) tells a robot near it, in the robot's own frame:
    where it is, the poses it will take within the next `rounds` rounds, and the robot's own sensing with
    the object's returns told apart (a robot that knows the object's footprint in its frame separates
    them: the nearest obstacle point that is not the object, and for the beams the object hides, the
    range behind it). Poses are x [m], y [m], heading [rad] of the object's centre."""

    length: float  # [m]
    width: float  # [m]
    pose: tuple[float, float, float]
    sweep: tuple[tuple[float, float, float], ...]  # in order, the first the pose after this round
    rounds: int
    clear_range: float  # [m] d_min without the object
    clear_bearing: float  # [rad]
    hidden: tuple[tuple[int, float], ...] = ()  # (beam, its range [m] without the object)


class StateMessage(NamedTuple):
    """What a robot broadcasts to its neighbours each round (kept to a few bytes on the wire).

    theta_d is in the sender's own frame; the receiver turns it into its own with rel_heading.
    cost is None for a robot that is U or has no route to the goal. A NamedTuple rather than a frozen
    dataclass: every robot builds about a dozen of these a round, and a tuple builds much faster.
    """

    round: int
    cls: SafetyClass
    cost: float | None
    theta_d: float | None = None  # [rad], SM only
    hops: int = 0  # length of the sender's route; breaks cost ties so zero-cost edges cannot loop
    seq: int = 0  # goal-issued route sequence number
    request: bool = False  # asks the goal for a sequence number newer than seq


class NodeReport(NamedTuple):
    """What a node knows after a round, for observers (monitor, result writer). Own frame only.

    A NamedTuple like StateMessage (every robot builds one a round); change one with _replace().
    """

    id: int
    round: int
    cls: SafetyClass
    gamma: float
    theta_d: float | None  # [rad] in the robot's own frame, in [0, pi)
    cost: float | None
    next_hop: int | None
    hops: int | None = None  # hops to the goal along the tree
    neighbors: tuple[int, ...] = ()
    seq: int = 0  # the route's sequence number
    request: bool = False  # asking the goal for a newer seq (no feasible route, or passing a request on)

    def settled_state(self) -> tuple[float | None, int | None, int, bool]:
        """What must stay unchanged for a few rounds before the swarm counts as converged: a seq
        flooding or a request travelling is still work in progress even while no cost moves."""
        return (self.cost, self.next_hop, self.seq, self.request)
