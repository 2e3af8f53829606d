"""Graph searches over the robots' neighbour graph, pure functions in the manner of networkx: a graph
is a `neighbors(node)` callable, an edge's weight a `weight(u, v)` callable that returns None for an
edge the search must not take."""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Mapping

Neighbors = Callable[[int], Iterable[int]]
Weight = Callable[[int, int], float | None]


def dijkstra(
    source: int, neighbors: Neighbors, weight: Weight, *, target: int | None = None
) -> tuple[dict[int, float], dict[int, int]]:
    """(distance, hops) from `source` of every node it reaches, over edges u -> v of weight(u, v) >= 0.
    Among equally short paths the one with fewer hops wins, then the lower node id, so a tree drawn
    from it cannot loop over zero-weight edges. With `target` the search stops once it is reached."""
    dist: dict[int, float] = {}
    hops: dict[int, int] = {}
    heap = [(0.0, 0, source)]
    while heap:
        d, h, u = heapq.heappop(heap)
        if u in dist:
            continue
        dist[u], hops[u] = d, h
        if u == target:
            break
        for v in neighbors(u):
            if v in dist:
                continue
            w = weight(u, v)
            if w is not None:
                heapq.heappush(heap, (d + w, h + 1, v))
    return dist, hops


def connected_components(nodes: Iterable[int], neighbors: Mapping[int, Iterable[int]]) -> list[list[int]]:
    """The connected groups of `nodes` in the graph restricted to them, each in discovery order."""
    nodes = list(nodes)
    members, seen = set(nodes), set()
    groups = []
    for i in nodes:
        if i in seen:
            continue
        seen.add(i)
        group, todo = [], [i]
        while todo:
            j = todo.pop()
            group.append(j)
            for k in neighbors.get(j, ()):
                if k in members and k not in seen:
                    seen.add(k)
                    todo.append(k)
        groups.append(group)
    return groups
