"""The world's links as columns (World.links) and the line-of-sight test's fast path: what sim_world/
world.py builds its readings from, apart, so that a reader of ground truth needs no readings."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

Floats = npt.NDArray[np.float64]
Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Links:
    """The line-of-sight graph and the nearest obstacles of one version of the world, as columns: what
    the readings are built from, for a reader of ground truth that needs no readings."""

    version: int
    ids: Ints  # the live robots, sorted
    poses: Floats  # their rows x, y, heading
    src: Ints  # every directed link by observer then neighbour, indices into ids
    dst: Ints
    d_min: Floats  # per robot
    p_near: Floats  # per robot: x, y of its nearest point of O or the walls

    @cached_property
    def adjacency(self) -> dict[int, tuple[int, ...]]:
        """Each robot's neighbours (ids ascending) by id, as World.neighbors gives them (a copy)."""
        ids = self.ids.tolist()
        dst = self.ids[self.dst].tolist()
        at = np.searchsorted(self.src, np.arange(len(ids) + 1)).tolist()
        return {rid: tuple(dst[at[k] : at[k + 1]]) for k, rid in enumerate(ids)}

    def groups(self, live: Ints) -> tuple[Ints, Ints]:
        """The connected groups of the robots `live` (sorted ids) in the graph restricted to them: their
        ids group after group, and each group's size. A live id the links do not hold is a group of its
        own. The same groups as sim_world/graph.py connected_components over `adjacency`, its
        specification (tests/test_convergence.py), in another order: by the smallest id in each, and
        ids ascending within it. Links run both ways (World._nearest_few keeps them so), so the graph
        is undirected."""
        n = len(live)
        if not n:
            return live, np.zeros(0, np.int64)
        pos = np.clip(np.searchsorted(live, self.ids), 0, n - 1)
        inside = live[pos] == self.ids
        both = inside[self.src] & inside[self.dst]
        u, v = pos[self.src[both]], pos[self.dst[both]]
        graph = csr_matrix((np.ones(len(u), np.int8), (u, v)), shape=(n, n))
        _, labels = connected_components(graph, directed=False)  # labels in order of first member
        order = np.argsort(labels, kind="stable")
        return live[order], np.bincount(labels).astype(np.int64)

    @cached_property
    def nearest(self) -> dict[int, tuple[float, tuple[float, float]]]:
        """By id: d_min and the nearest point, as World.nearest_obstacle gives them."""
        d, p = self.d_min.tolist(), self.p_near.tolist()
        return {rid: (d[k], (p[k][0], p[k][1])) for k, rid in enumerate(self.ids.tolist())}


def clear_segments(
    blocked: Callable[[Floats, Floats], Bools], xy: Floats, a: Ints, b: Ints, d_min: Floats, length: Floats
) -> Bools:
    """~blocked(xy[a], xy[b]) (the rule: whether a segment meets O), asking it only of the segments
    O could block: the open discs of radius d_min about the two ends are free of O, and when the radii
    add up to more than the length (with a margin far above the rounding of d_min) they cover the
    segment."""
    out = np.ones(len(a), dtype=bool)
    doubt = np.flatnonzero(d_min[a] + d_min[b] <= length * (1 + 1e-9) + 1e-9)
    out[doubt] = ~blocked(xy[a[doubt]], xy[b[doubt]])
    return out
