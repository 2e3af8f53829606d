"""result.json: the run as an observer assembles it, global coordinates from the world's ground truth.

Agents report only what they know in their own frames (their cost model's reports); here the
observer pairs each report with the robot's true pose, so theta_d is turned into the global frame and
the path drawn. What a model adds (per-bin costs, a path of states, how the object is carried along
it) is its Truth's (sim_world/reference/truth.py).
"""

from __future__ import annotations

import itertools
import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from agent.core.classify import classify
from agent.core.geometry import mod_pi
from agent.core.types import SafetyClass
from agent.protocol.messages import cost_to_map
from sim_world.graph import dijkstra
from sim_world.json_text import dumps_indented
from sim_world.modes import PRIVATE_FILE, SHARED_FILE
from sim_world.reference.truth import Planned, truth_of
from sim_world.scenario import Scenario
from sim_world.world import World

RESULT_VERSION = 4  # 2: status, reason and totals; 3: carry; 4: a model's states and bins

# A run's status (docs/result-format.md): it settled; it ran and gave up; it never got to plan.
CONVERGED, NOT_CONVERGED, FAILED = "converged", "not converged", "failed"

RESULT_NAME, PICTURE_NAME, ANIMATION_NAME = "result.json", "network.png", "transport.gif"
# What a run writes into its folder besides those two, by name: clear_outputs touches nothing else.
_EVENT_SNAPSHOTS = ("events", ("before.json", "event-*.json"))  # deploy/observe/faults.py snapshot
_LAUNCHER_LOGS = ("logs", ("*.log", "pids", "monitor.progress"))  # deploy/launch/supervisor.py
# A temporary file of write_atomically is this old before clear_outputs takes it for a killed
# writer's: a younger one may be another run's, about to be renamed into place.
_ABANDONED_TEMP_S = 60.0


def follow_path(next_hop: Mapping[int, int | None], start: int, goal: int) -> list[int]:
    """start, next_hop(start), ... goal; empty if the chain breaks or loops before the goal."""
    path, seen = [start], {start}
    while path[-1] != goal:
        nxt = next_hop.get(path[-1])
        if nxt is None or nxt in seen:
            return []
        path.append(nxt)
        seen.add(nxt)
    return path


def path_length(path: list[int], poses: Mapping[int, tuple[float, float, float]]) -> float:
    return sum(
        math.hypot(poses[b][0] - poses[a][0], poses[b][1] - poses[a][1]) for a, b in itertools.pairwise(path)
    )


def shortest_length(world: World, start: int, goal: int) -> float | None:
    """P_shortest (reading note 7): the shortest Euclidean path over the traversable robots' graph.
    shortest_length_spec as columns (the world's links, scipy's Dijkstra): the same lengths from the same
    math.hypot, the same sums along the same shortest path, so the same float."""
    links = world.links()
    ids, obj = links.ids, world.scenario.obj
    at = np.searchsorted(ids, [start, goal])
    if not all(k < len(ids) and ids[k] == rid for k, rid in zip(at.tolist(), (start, goal), strict=True)):
        return None
    d_min = links.d_min
    ok = (d_min >= obj.max_dim / 2.0) | (d_min >= obj.min_dim / 2.0)  # classify's S or SM, not U
    s, g = at.tolist()
    if not (ok[s] and ok[g]):
        return None
    if s == g:
        return 0.0
    from scipy.sparse import csr_matrix  # not at import: a launcher that never builds a result skips it
    from scipy.sparse.csgraph import dijkstra as csgraph_dijkstra

    take = ok[links.dst]
    src, dst = links.src[take], links.dst[take]
    xy = links.poses[:, :2]
    dx, dy = (xy[dst] - xy[src]).T.tolist() if len(src) else ([], [])
    w = np.fromiter(map(math.hypot, dx, dy), np.float64, len(src))
    graph = csr_matrix((w, (src, dst)), shape=(len(ids), len(ids)))
    length = float(csgraph_dijkstra(graph, indices=s)[g])
    return length if math.isfinite(length) else None


def shortest_length_spec(world: World, start: int, goal: int) -> float | None:
    """P_shortest (reading note 7): the shortest Euclidean path over the traversable robots' graph (the
    specification of shortest_length)."""
    obj = world.scenario.obj
    ok = {i for i in world.robot_ids() if classify(world.nearest_obstacle(i)[0], obj) is not SafetyClass.U}
    if start not in ok or goal not in ok:
        return None
    poses, adj = world.poses(), world.neighbors()

    def length(u: int, v: int) -> float | None:
        return math.hypot(poses[v][0] - poses[u][0], poses[v][1] - poses[u][1]) if v in ok else None

    return dijkstra(start, adj.__getitem__, length, target=goal)[0].get(goal)


def build_result(
    world: World,
    reports: Mapping[int, Any],
    *,
    converged: bool,
    rounds: int,
    messages: int,
    bytes_sent: int,
    wall_s: float,
    transport: str,
    status: str | None = None,
    reason: str | None = None,
    totals: Mapping[str, Any] | None = None,
    reference: Planned | None = None,
) -> dict[str, Any]:
    """The result of a run; status defaults to what `converged` says, reason says why it is not
    converged (None when it is). The scenario's cost model (its Truth, sim_world/reference/truth.py) reads the
    reports (one of another model counts as none), follows the path and carries the object along it
    (with `reference`, the model's reference of this world, if the caller planned it already)."""
    scn: Scenario = world.scenario
    truth = truth_of(scn.cost)
    poses = world.poses()
    robots: list[dict[str, Any]] = []
    for i in world.robot_ids():
        x, y, heading = poses[i]
        rep, own = truth.robot(reports.get(i))
        robots.append(
            {
                "id": i,
                "x": x,
                "y": y,
                "heading": heading,
                "class": rep.cls.value if rep else None,
                "theta_d": mod_pi(rep.theta_d + heading) if rep and rep.theta_d is not None else None,
                "gamma": rep.gamma if rep else None,
                "cost": rep.cost if rep else None,
                "next_hop": rep.next_hop if rep else None,
                "neighbors": sorted(rep.neighbors) if rep else [],
                **own,
            }
        )
    path: list[int] = []
    states: list[Any] | None = None
    if scn.start in poses and scn.goal in poses:
        path, states = truth.path(
            {i: r for i, r in reports.items() if i in poses}, robots, scn.start, scn.goal
        )
    planned = path_length(path, poses)
    shortest = shortest_length(world, scn.start, scn.goal) if path else None
    gam = {r["id"]: r["gamma"] for r in robots}
    carry = truth.carry(world, path, states, reference)
    return {
        "version": RESULT_VERSION,
        "scenario": scn.name,
        "status": status or (CONVERGED if converged else NOT_CONVERGED),
        "reason": reason,
        "transport": transport,
        "converged": converged,
        "rounds": rounds,
        "start": scn.start,
        "goal": scn.goal,
        "cost_params": cost_to_map(scn.cost),
        "doors": {d.name: world.door_closed(d.name) for d in scn.doors},
        "robots": robots,
        "path": path,
        **({} if states is None else {"states": [list(s) for s in states]}),
        "path_cost": next((r["cost"] for r in robots if r["id"] == scn.start), None) if path else None,
        "path_length": planned,
        "shortest_length": shortest,
        # psi = P_shortest / P_planned; a start that is the goal has psi 1, no path has psi 0.
        "psi": (shortest / planned if planned > 0 else 1.0) if path and shortest is not None else 0.0,
        "path_gamma": sum(gam[i] for i in path) / len(path) if path else 0.0,
        "carry": carry,
        # the world service's epoch, which drew the scans' noise the robots planned from (verify's)
        **({"noise_epoch": world.epoch} if scn.noisy_scan else {}),
        "messages": messages,
        "bytes": bytes_sent,
        "wall_s": wall_s,
        "totals": dict(totals or {}),
    }


def failed_result(world: World, reason: str, *, transport: str) -> dict[str, Any]:
    """The result of a run that never got to plan (or whose planning nobody observed to its end):
    every robot where the world puts it, nothing computed, status "failed" and why."""
    return build_result(
        world,
        {},
        converged=False,
        rounds=0,
        messages=0,
        bytes_sent=0,
        wall_s=0.0,
        transport=transport,
        status=FAILED,
        reason=reason,
    )


def write_atomically(path: Path, write: Callable[[IO[bytes]], object], mode: int = PRIVATE_FILE) -> Path:
    """Write `path` by write(f) into a temporary file of a unique name beside it, then rename that over
    `path`: a reader sees the old file or the whole new one, never half of one, and two writers into
    one folder never share a temporary file (the later rename wins). A writer that fails leaves no
    temporary file; one killed in the middle leaves `.NAME.*.tmp`, which clear_outputs removes. The
    file gets `mode` whatever the umask (sim_world/modes.py: 0600 unless it is there to be shared)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_result(out_dir: Path, result: dict[str, Any]) -> Path:
    data = dumps_indented(result)
    return write_atomically(out_dir / RESULT_NAME, lambda f: f.write(data), SHARED_FILE)


def _remove_abandoned(folder: Path, name: str) -> None:
    """write_atomically's temporaries of `name` (a glob pattern) in folder that no writer will rename
    any more: older than a minute."""
    for tmp in folder.glob(f".{name}.*.tmp"):
        try:
            if time.time() - tmp.stat().st_mtime > _ABANDONED_TEMP_S:
                tmp.unlink()
        except FileNotFoundError:  # its writer renamed it meanwhile
            pass


def clear_outputs(out_dir: Path, *, logs: bool = True, events: bool = True) -> None:
    """Remove what an earlier run left in out_dir, so that nothing of it stands beside this run's
    files: result.json, network.png, transport.gif, with `events` the event snapshots (events/) and with `logs` a
    launcher's logs (logs/). Only the names a run writes are removed; whatever else in the folder stays."""
    for name in (RESULT_NAME, PICTURE_NAME, ANIMATION_NAME):
        (out_dir / name).unlink(missing_ok=True)
        _remove_abandoned(out_dir, name)
    for sub, patterns in [*([_EVENT_SNAPSHOTS] if events else []), *([_LAUNCHER_LOGS] if logs else [])]:
        folder = out_dir / sub
        if not folder.is_dir():
            continue
        for pattern in patterns:
            for f in folder.glob(pattern):
                f.unlink(missing_ok=True)
            _remove_abandoned(folder, pattern)  # snapshots are written by write_atomically too
        try:
            folder.rmdir()
        except OSError:  # something else lives there: it stays, and so does the folder
            pass
