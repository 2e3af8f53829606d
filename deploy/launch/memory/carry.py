"""`swarmpath run --carry --transport memory`: plan in lock-step rounds, then carry the object along the
tree round by round while the swarm keeps planning (sim_world/transport/carried.py Carrying holds the
object beside the World).

The object sets off at the transport's start_round, or once the swarm has settled. Each round the
events due fire (an event with a round at that round, one without once the swarm has settled after the
one before, as without a transport; an object that sets off once settled does so first, as over
Zenoh; while the object is carried, an event with a round fires at it even if the one before has not
settled, since robots making way may keep the swarm from settling until the object arrives), every
robot steps, and the object moves. The swarm counts as settled QUIET_ROUNDS rounds
after its last change; a guide's silence or a blocked way becomes a stop only then. The run ends once
the object has arrived or stopped and every event has fired and settled, or at max_rounds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from agent.core.makeway import where_to
from agent.core.models import model_of, model_part
from agent.core.types import Mission
from agent.protocol.messages import QUIET_ROUNDS
from deploy.launch.memory.lockstep import LockStep, Outcome, RoundStats, outcome
from sim_world.convergence import quiet
from sim_world.events import Event, cut_short, snapshot_of
from sim_world.local_actuator import WorldActuator
from sim_world.transport.carried import Carrying, LiveReports, planned_poses
from sim_world.transport.spec import TransportSpec
from sim_world.world import World


def carry_memory(
    world: World,
    mission: Mission,
    spec: TransportSpec,
    *,
    events: tuple[Event, ...] = (),
    max_rounds: int | None = None,
    watch: Callable[[LockStep[Any], Carrying], None] | None = None,
) -> tuple[Outcome, Carrying]:
    """The planning's Outcome and the transport (Carrying) of one in-memory run; `watch` sees the swarm
    and the transport after every round (an observer: deploy/experiments/flaps.py counts next hops)."""
    t0 = time.perf_counter()
    swarm: LockStep[Any] = model_part(model_of(mission), lambda p: p.lockstep)(
        world, mission, mission.rule, events=events
    )
    ready_s = time.perf_counter() - t0
    carrying = Carrying(world, LiveReports(lambda: swarm.reports), spec)
    limit = max_rounds if max_rounds is not None else 4 * len(world.robot_ids()) + 20 + 100_000
    trace: list[RoundStats] = []
    records: list[dict[str, Any]] = []
    pending = list(events)
    fired: tuple[Event, int] | None = None  # the last event fired, while the swarm has not settled on it
    last_change = -1
    converged = False
    while swarm.round < limit:
        nxt = swarm.round + 1
        settled_now = swarm.round >= 0 and quiet(swarm.round, last_change, QUIET_ROUNDS)
        if fired is not None and settled_now:
            records.append(_record(swarm, *fired, last_change))
            fired = None
        due = pending[0].round if pending else None
        if (
            fired is not None
            and due is not None
            and nxt >= due
            and carrying.state is not None
            and not carrying.done
        ):
            # While robots make way the swarm may not settle before the object arrives: an event given
            # a round fires at it, the one before recorded as it stands (not settled)
            records.append(cut_short(_record(swarm, *fired, last_change)))
            fired = None
        starts = due is None and settled_now and (carrying.state is not None or spec.start_round is not None)
        if pending and fired is None and ((due is not None and nxt >= due) or starts):
            event = pending.pop(0)
            swarm.fire(event)
            fired = (event, nxt)
            settled_now = False
        stats = swarm.step()
        trace.append(stats)
        if stats.changed:
            last_change = stats.round
        settled_now = quiet(stats.round, last_change, QUIET_ROUNDS) and fired is None
        converged = quiet(stats.round, last_change, QUIET_ROUNDS)
        if carrying.state is None:
            begin = spec.start_round
            if (begin is not None and stats.round >= begin) or (begin is None and settled_now):
                carrying.begin(stats.round, planned_poses(world, swarm.reports))
                make_way(world, carrying, stats.round)
        elif not carrying.done:
            carrying.step(stats.round, settled=settled_now)
            make_way(world, carrying, stats.round)
        if watch is not None:
            watch(swarm, carrying)
        if carrying.done and not pending and fired is None and converged:
            break
    if fired is not None:
        records.append(_record(swarm, *fired, last_change))
    done = outcome(swarm, t0, (converged, last_change, trace, records), swarm.refused)
    done.ready_s = ready_s
    return swarm.judged(done), carrying


def _record(swarm: LockStep[Any], event: Event, fired: int, last_change: int) -> dict[str, Any]:
    path, cost = swarm.path_now()
    best = model_of(swarm.mission).best
    routes = {rid: best(r) for rid, r in swarm.reports.items()}
    return event.record(
        fired_round=fired,
        gone_round=fired if event.ends_agents() else None,
        reconverged_round=max(last_change, fired),
        converged=quiet(swarm.round, last_change, QUIET_ROUNDS),
        path=path,
        path_cost=cost,
        snapshot=snapshot_of({rid: (r.cost, r.next_hop) for rid, r in routes.items()}),
    )


def make_way(world: World, carrying: Carrying, round_no: int) -> None:
    """The robots' part of a round while the object moves: each robot that the object's coming sweep
    covers chooses, from its own reading, where to go (agent/core/makeway.py) and asks its actuator
    (sim_world/local_actuator.py: the world moves it); all decide on the same round's readings."""
    if not carrying.spec.make_way:
        carrying.check_places()
        return
    readings = world.sense_all()
    for rid, reading in readings.items():
        goal = where_to(reading)
        if goal is None:
            continue
        ops: list[dict[str, Any]] = []
        WorldActuator(world, rid, ops.append).move_to(goal[0], goal[1], 0.0)
        carrying.made_way(rid, math.hypot(*goal), ops[0] | {"round": round_no})
    carrying.check_places()
