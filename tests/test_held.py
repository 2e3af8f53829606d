"""SwarmView's looks as columns (deploy/observe/held.py: converged, status, totals) against the reports
read robot by robot (sim_world/convergence.py converged, the specification; status and totals as
they were written per robot, below): the same verdicts and figures, round after round, for a swarm
of packed processes and robots alone, with a door closing, robots leaving, reports dropped and
forgotten, reading versions behind the world's, and robots of a process that speak alone."""

from __future__ import annotations

import itertools
import statistics
from collections import Counter
from typing import Any

import numpy as np
import pytest
from test_report_batch import STATS, columns, feed, view_of

from agent.protocol.keys import Keys
from agent.protocol.report_batch import ReportBatcher
from agent.protocol.reports import Stats, encode_report
from deploy.launch.memory.paper import MemorySwarm
from deploy.observe.packed_view import stats_once
from deploy.observe.view import SwarmView
from sim_world import convergence
from sim_world.events import CloseDoor, RemoveRobots
from sim_world.scenario import load_scenario
from sim_world.world import World


def status_spec(v: SwarmView) -> dict[str, Any]:
    live = v.live()
    reps = [v.reports[i] for i in live if i in v.reports]
    last = max((v.reports[i].changed for i in live if i in v.reports), default=0)
    start = v.scenario.start
    rounds = [r.round for r in reps]
    return {
        "robots": len(v.world.robot_ids()),
        "alive": len(live),
        "reported": len(reps),
        "round": max(rounds, default=-1),
        "min_round": min(rounds, default=-1),
        "last_change": last,
        "settled": sum(1 for r in reps if convergence.quiet(r.round, r.changed, v.quiet)),
        "reachable": sum(1 for r in reps if r.node.cost is not None),
        "path_cost": v.reports[start].node.cost if start in v.reports else None,
        "unresolved": len(v._unresolved().intersection(live)),
        "bad_messages": sum(s.bad for s in stats_once(reps)) + v.bad_reports,
        "refused_reports": dict(v.refused),
    }


def totals_spec(v: SwarmView) -> dict[str, Any]:
    st = stats_once([v.reports[i] for i in v.live() if i in v.reports])
    medians = [s.round_ms for s in st if s.round_ms is not None]
    reasons: Counter[str] = Counter()
    for s in st:
        reasons.update(s.bad_reasons or {})
    return {
        "messages": sum(s.received for s in st),
        "bytes": sum(s.bytes_received for s in st),
        "sent": sum(s.sent for s in st),
        "bad": sum(s.bad for s in st),
        "bad_reasons": dict(sorted(reasons.items())),
        "refused_reports": dict(sorted(v.refused.items())),
        "unresolved": len(v.unresolved_live()),
        "dropped_timeout": sum(s.dropped_timeout for s in st),
        "dropped_liveliness": sum(s.dropped_liveliness for s in st),
        "jumps": sum(s.jumps for s in st),
        "repeats": sum(s.repeats for s in st),
        "round_ms_median": round(statistics.median(medians), 3) if medians else None,
    }


def same_looks(v: SwarmView, rnd: int) -> None:
    ids, sizes = v.components()
    groups = [ids[a:b] for a, b in itertools.pairwise([0, *itertools.accumulate(sizes)])]
    for since in (0, rnd - 4, rnd, rnd + 1):
        spec = convergence.converged(v.reports, groups, v.truth["sv"], since=since, rounds=v.quiet)
        assert v.converged(since) == spec, (rnd, since)
    assert v.status() == status_spec(v), rnd
    assert v.totals() == totals_spec(v), rnd


@pytest.mark.parametrize("seed", range(4))
def test_the_columns_say_what_the_reports_say_robot_by_robot(seed: int) -> None:
    rng = np.random.default_rng(seed)
    scn = load_scenario("fig8_doors")
    ids = World(scn).robot_ids()
    procs = [(0, 30), (31, 59)]  # packed; the rest speak alone (as a rogue's liar or a robot between gaps)
    swarm = MemorySwarm(World(scn), scn.mission)
    batchers = {p: ReportBatcher(*p, full_every=int(rng.integers(2, 9))) for p in procs}
    v = view_of(scn, ids, sv=1)
    keys = Keys()
    settled: dict[int, tuple] = {}
    changed: dict[int, int] = {}
    converged_once = False
    for rnd in range(90):
        if rnd == 25:
            swarm.fire(CloseDoor("upper"))
        if rnd == 50:
            swarm.fire(RemoveRobots((5, 70)))
            for i in (5, 70):
                v.on_alive(keys.alive(i), False)
        swarm.step()
        reports = swarm.reports
        for i, rep in reports.items():
            if settled.get(i) != rep.settled_state():
                changed[i] = rep.round
            settled[i] = rep.settled_state()
        sv = 0 if rnd < 8 else 1
        stats = Stats(*STATS[:12], float(rnd % 7), {"undecodable": rnd % 3} if rnd % 3 else None)
        for lo, hi in procs:
            mine = [reports[i] for i in sorted(reports) if lo <= i <= hi]
            if rng.random() < 0.1:
                continue  # a batch lost
            feed(v, lo, hi, batchers[(lo, hi)].encode(rnd, **columns(mine, sv, stats)))
        for i in sorted(reports):
            alone = i > procs[-1][1] or (i == 12 and rnd > 60)  # robot 12 speaks alone from here on
            if alone and rng.random() < 0.9:
                version = None if i % 5 == 0 else sv
                own = encode_report(reports[i], changed=changed[i], sense_version=version, stats=STATS)
                v.on_report(i, own, 0.0)
        if rng.random() < 0.1:
            v.drop([int(x) for x in rng.choice(ids, 3)])
        if rng.random() < 0.05:
            v.forget(int(rng.choice(ids)))
        if rnd == 70:
            v.truth["sv"][int(rng.choice(ids))] = 7  # a reading the robots have not had
        same_looks(v, rnd)
        converged_once |= v.converged()
    assert converged_once
