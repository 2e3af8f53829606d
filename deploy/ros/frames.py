"""A run as frames: what the ROS output shows of it at one round, in the world's frame.

A frame holds every robot's true pose and what it reported (class, cost, next hop), the start's path,
the carried object's poses along it with the ones that collide, the doors, and the scans when the
world changed. Two sources make them:

- `Framer.frame` from a World and the robots' reports (the memory runner's, round by round: a live
  recording); the path and the carry are the cost model's Truth's, as result.json's are;
- `folder_frames` from a finished run's folder: its timeline (deploy/observe/timeline.py, a few
  records a second), the monitor's event snapshots and its result.json. The timeline keeps each
  robot's best next hop only, so between snapshots the path is the chain of next hops and, for a
  model whose plan is over more than robots (a result with `states`), the object's poses are those of
  the snapshots.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sim_world.carry import clearances
from sim_world.reference.truth import truth_of
from sim_world.world import World

Floats = npt.NDArray[np.float64]
Bools = npt.NDArray[np.bool_]
CLASS_NAMES = ("S", "SM", "U")  # the timeline's class codes, in order


@dataclass(frozen=True)
class Robot:
    id: int
    x: float
    y: float
    heading: float
    cls: str | None  # "S", "SM", "U"; None: nothing reported yet
    cost: float | None
    next_hop: int | None
    alive: bool = True


@dataclass(frozen=True)
class Frame:
    round: int
    robots: tuple[Robot, ...]
    path: tuple[int, ...]
    path_cost: float | None
    poses: Floats  # rows x [m], y [m], theta [rad]: the carried object's poses along the path
    collides: Bools  # per pose: its footprint touches an obstacle, a closed door or the arena's edge
    doors: Mapping[str, bool]  # closed?
    scans: Mapping[int, tuple[float, ...]] | None = field(default=None)  # None: as in the frame before
    # the carried object where it is now, as the world service keeps it (sim_world/transport/record.py:
    # "pose" [x, y, theta], "status", "reason"?); None: nothing carried
    carried: Mapping[str, Any] | None = None


def _no_poses() -> tuple[Floats, Bools]:
    return np.empty((0, 3)), np.empty(0, dtype=bool)


def collisions(world: World, poses: Floats) -> Bools:
    """Per pose, does the object's footprint touch something (sim_world/carry.py's rule)?"""
    if len(poses) == 0:
        return np.empty(0, dtype=bool)
    clear = clearances(poses, world.scenario.obj, world.obstacle_geometry(), world.bounds)
    return np.asarray(clear <= 0.0)


def follow(next_hops: Mapping[int, int | None], start: int, goal: int) -> tuple[int, ...]:
    """The chain of next hops from start to goal; () if it breaks or loops."""
    path, at = [start], start
    while at != goal:
        nxt = next_hops.get(at)
        if nxt is None or nxt in path:
            return ()
        path.append(nxt)
        at = nxt
    return tuple(path)


class Framer:
    """Frames of one live run: the path's carry is computed again only when the path, its states or
    the world changed; the scans go into a frame only when the world changed."""

    def __init__(self, world: World) -> None:
        self.truth = truth_of(world.scenario.cost)
        self._carry_key: Any = None
        self._carry: tuple[Floats, Bools] = _no_poses()
        self._scans_version: Any = None

    def frame(
        self,
        world: World,
        reports: Mapping[int, Any],
        round_: int,
        live: set[int] | None = None,
        carried: Mapping[str, Any] | None = None,
    ) -> Frame:
        """The frame of round_; `live`: the robots whose agents are live (None: all); `carried`: the
        object's record now, if one is carried."""
        scn = world.scenario
        poses = world.poses()
        robots, rows = [], []
        for i in world.robot_ids():
            rep, _own = self.truth.robot(reports.get(i))
            x, y, heading = poses[i]
            robots.append(
                Robot(
                    i,
                    x,
                    y,
                    heading,
                    rep.cls.value if rep else None,
                    rep.cost if rep else None,
                    rep.next_hop if rep else None,
                    alive=live is None or i in live,
                )
            )
            rows.append({"id": i, "next_hop": rep.next_hop if rep else None})
        path: list[int] = []
        states: Sequence[Any] | None = None
        if scn.start in poses and scn.goal in poses:
            here = {i: r for i, r in reports.items() if i in poses}
            path, states = self.truth.path(here, rows, scn.start, scn.goal)
        version = (id(world), world.version)  # an observer may be handed a new world
        key = (tuple(path), None if states is None else tuple(map(tuple, states)), version)
        if key != self._carry_key:
            self._carry_key = key
            block = self.truth.carry(world, path, states, None)
            planned = np.asarray(block["poses"], dtype=float).reshape(-1, 3)
            self._carry = planned, collisions(world, planned)
        scans = None
        if version != self._scans_version:
            self._scans_version = version
            scans = world.sensed_scans()
        cost = next((r.cost for r in robots if r.id == scn.start), None) if path else None
        return Frame(
            round=max(round_, 0),
            robots=tuple(robots),
            path=tuple(path),
            path_cost=cost,
            poses=self._carry[0],
            collides=self._carry[1],
            doors={d.name: world.door_closed(d.name) for d in scn.doors},
            scans=scans,
            carried=carried,
        )


def folder_frames(folder: Path) -> tuple[World, list[Frame]]:
    """The world as the run began and the frames of a finished run's folder; ValueError, with the
    file and what is wrong, if they are not a run's.

    In round order: the timeline's records (the robots' rows as the monitor took them, at the round
    it took them); for each scenario event, a frame at its fired_round (the world changed, the tree
    not yet: the old path's box may now collide) and the monitor's snapshot once the swarm settled
    again (events/event-N.json, at reconverged_round; events/before.json before the first); last,
    result.json. The world follows the events at their fired_round; the timeline's own record of a
    world change is written up to a record's interval later, so it drives the world only in a run
    without scenario events (changes injected by hand)."""
    from deploy.observe.timeline import read_timeline
    from sim_world.events import event_from_record
    from sim_world.result import RESULT_NAME
    from sim_world.scenario import ScenarioError
    from sim_world.service import world_from_truth
    from sim_world.world_ops import OpError, apply_op

    result = _json(folder / RESULT_NAME, f"is {folder} a run's --out folder?")
    if not isinstance(result, dict) or not isinstance(result.get("robots"), list):
        raise ValueError(f"{folder / RESULT_NAME}: not a swarmpath result (no robots)")  # noqa: TRY004
    header, records = read_timeline(folder)
    try:
        world = world_from_truth(header["truth"])
        first = world_from_truth(header["truth"])
    except (KeyError, TypeError, ScenarioError, OpError) as exc:
        raise ValueError(f"{folder / 'timeline.msgpack'}: its header holds no world: {exc}") from None
    events = result.get("events") or []
    steps: list[tuple[int, int, str, Any]] = [
        (max(int(r.get("round", -1)), 0), 1, "record", r) for r in records
    ]
    for k, ev in enumerate(events):
        steps.append((int(ev["fired_round"]), 0, "fire", ev))
        snap = _json(folder / "events" / f"event-{k}.json", None)
        if snap is not None:
            steps.append((int(ev["reconverged_round"]), 2, "snapshot", snap))
    before = _json(folder / "events" / "before.json", None) if events else None
    if before is not None:
        steps.append(
            (min(int(before.get("rounds", 0)), int(events[0]["fired_round"]) - 1), 2, "snapshot", before)
        )
    steps.sort(key=lambda s: (s[0], s[1]))  # stable: records keep their order
    truth = truth_of(world.scenario.cost)
    plans_robots = "states" not in result  # a model that plans over robots alone: its carry follows the hops
    rows: dict[int, list[Any]] = {}
    dead: set[int] = set()
    frames: list[Frame] = []
    scans_version = -1
    carry_key: Any = None
    carried = _no_poses()
    where = folder / "timeline.msgpack"
    try:
        for round_, _order, kind, item in steps:
            if kind == "fire":
                where = folder / RESULT_NAME
                event_from_record(item).apply(world)
                frame = (
                    _refit(frames[-1], world, round_) if frames else _record_frame(world, {}, set(), round_)
                )
            elif kind == "snapshot":
                frame = _result_frame(world, item, round_)
            else:
                where = folder / "timeline.msgpack"
                for op in [] if events else item.get("ops", []):
                    apply_op(world, op)
                rows.update((r[0], r) for r in item.get("rows", []))
                if "dead" in item:
                    dead = set(item["dead"])
                frame = _record_frame(world, rows, dead, round_)
                if plans_robots and (frame.path, world.version) != carry_key:
                    carry_key = frame.path, world.version
                    block = truth.carry(world, list(frame.path), None, None)
                    poses = np.asarray(block["poses"], dtype=float).reshape(-1, 3)
                    carried = poses, collisions(world, poses)
                if plans_robots:
                    frame = _with(frame, poses=carried[0], collides=carried[1])
                elif frames and frames[-1].path == frame.path:  # the same robots: the poses planned last
                    frame = _with(frame, poses=frames[-1].poses, collides=collisions(world, frames[-1].poses))
            if world.version != scans_version:
                scans_version = world.version
                frame = _with(frame, scans=world.sensed_scans())
            _append(frames, frame)
    except (KeyError, TypeError, IndexError, ValueError, OpError) as exc:
        raise ValueError(f"{where}: a record that is not a run's: {exc}") from None
    last = _result_frame(world, result, max([int(result.get("rounds", 0))] + [f.round for f in frames[-1:]]))
    if world.version != scans_version:
        last = _with(last, scans=world.sensed_scans())
    _append(frames, last)
    carried_block = result.get("carried")
    return first, (with_object(frames, carried_block) if isinstance(carried_block, dict) else frames)


def with_object(frames: list[Frame], carried: Mapping[str, Any]) -> list[Frame]:
    """The frames with the carried object where result.json's `carried` block has it at each one's
    round, and a frame more (the one before, the object moved on) for every round the object moved
    in between: it moves every round, the timeline's records come a few a second."""
    from sim_world.transport.record import record_at

    rounds = sorted({int(p[0]) for p in carried.get("poses", [])} | {f.round for f in frames})
    out: list[Frame] = []
    k = 0
    for r in rounds:
        while k < len(frames) and frames[k].round <= r:
            out.append(_with(frames[k], carried=record_at(carried, frames[k].round)))
            k += 1
        if out and out[-1].round < r:
            out.append(_with(out[-1], round=r, scans=None, carried=record_at(carried, r)))
    return out


def _json(path: Path, missing: str | None) -> Any:
    """The JSON in path; None if it is missing and `missing` is None, else ValueError saying `missing`."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        if missing is None:
            return None
        raise ValueError(f"{path}: no {path.name} ({missing})") from None
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not readable as JSON: {exc}") from None


def _refit(frame: Frame, world: World, round_: int) -> Frame:
    """The frame before a change of the world, in the world after it: the same tree and path (the
    robots have not heard yet), the box's poses checked again, robots gone left out, new ones unheard."""
    poses = world.poses()
    kept = tuple(r for r in frame.robots if r.id in poses)
    ids = {r.id for r in kept}
    new = tuple(Robot(i, *poses[i], None, None, None) for i in poses if i not in ids)
    doors = {d.name: world.door_closed(d.name) for d in world.scenario.doors}
    return _with(
        frame,
        round=round_,
        robots=kept + new,
        collides=collisions(world, frame.poses),
        doors=doors,
        scans=None,
    )


def _append(frames: list[Frame], frame: Frame) -> None:
    """One frame per round: a later one of the same round (the records before the start are all at
    round 0, the result may be of the last record's round) replaces it, keeping the scans it sent."""
    if frames and frames[-1].round == frame.round:
        kept = frames.pop().scans
        if frame.scans is None and kept is not None:
            frame = _with(frame, scans=kept)
    frames.append(frame)


def _with(frame: Frame, **changes: Any) -> Frame:
    from dataclasses import replace

    return replace(frame, **changes)


def _record_frame(world: World, rows: Mapping[int, list[Any]], dead: set[int], round_: int) -> Frame:
    scn = world.scenario
    robots = []
    for i, (x, y, heading) in world.poses().items():
        row = rows.get(i)
        robots.append(
            Robot(
                i,
                x,
                y,
                heading,
                CLASS_NAMES[row[1]] if row else None,
                row[2] if row else None,
                row[3] if row else None,
                alive=i not in dead,
            )
        )
    hops = {r.id: r.next_hop for r in robots if r.alive}
    path = follow(hops, scn.start, scn.goal) if scn.start in hops and scn.goal in hops else ()
    cost = rows[scn.start][2] if path else None
    poses, collides = _no_poses()
    doors = {d.name: world.door_closed(d.name) for d in scn.doors}
    return Frame(max(round_, 0), tuple(robots), path, cost, poses, collides, doors)


def _result_frame(world: World, result: Mapping[str, Any], round_: int) -> Frame:
    """A result (result.json, or a monitor's snapshot of one) as the frame of round_: its tree, path
    and carry, the carry checked against the world as it is."""
    robots = tuple(
        Robot(r["id"], r["x"], r["y"], r["heading"], r["class"], r["cost"], r["next_hop"])
        for r in result["robots"]
    )
    poses = np.asarray(result.get("carry", {}).get("poses", []), dtype=float).reshape(-1, 3)
    return Frame(
        round=round_,
        robots=robots,
        path=tuple(result.get("path", [])),
        path_cost=result.get("path_cost"),
        poses=poses,
        collides=collisions(world, poses),
        doors={d.name: world.door_closed(d.name) for d in world.scenario.doors},
    )
