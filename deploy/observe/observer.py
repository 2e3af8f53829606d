"""`python -m deploy.observe.observer --cfg FILE --alive N --out DIR`: the tree of the robots alive now.

An observer like the monitor (deploy.observe.view.SwarmView), but for a swarm that is already running
and keeps running: it never starts the swarm and does not exit when the monitor would. It waits until
exactly N robots hold a liveliness token (e.g. after a host was cut off: only the others), then until
every live robot has run 2 * QUIET_ROUNDS rounds past that moment (sim_world.convergence.Baseline)
and the swarm is quiet again (SwarmView.converged over the live robots), and writes DIR/result.json
for the live robots only: the world of the ground truth without the robots that are gone, and each
reported neighbour list without them, with the live robots' totals (their refused messages by reason
among them). That file compares with the reference planner run on the same reduced world.

It clears an earlier run's result from DIR first (docs/result-format.md, "The run's folder").
Prints `ready observe` once subscribed and `result {...}` when the file is written; exits 1 on timeout.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

import zenoh

from agent.flags import non_negative_int, seconds
from agent.protocol.keys import Keys, add_swarm_arg
from agent.zenoh.config import add_zenoh_args, config_from_args
from agent.zenoh.hub import Hub
from deploy.observe.view import SwarmView, watch
from sim_world import world_client
from sim_world.convergence import Baseline
from sim_world.result import build_result, clear_outputs, write_result


async def observe(conf: zenoh.Config, keys: Keys, out: Path, *, alive: int, timeout: float = 60.0) -> int:
    loop = asyncio.get_running_loop()
    wake = asyncio.Event()
    clear_outputs(out, logs=False)  # a result left in DIR from before is never taken for this one's
    with zenoh.open(conf) as session:
        hub = Hub(session, loop)
        try:
            await world_client.wait_world(hub, keys, timeout=10.0)
            view = SwarmView(await world_client.truth(hub, keys))

            watch(hub, keys, view, wake)
            print("ready observe", flush=True)
            give_up = loop.time() + timeout
            baseline = Baseline(alive)
            while loop.time() < give_up:
                live = view.live()
                baseline.update(live, view.reports)
                if baseline.passed(view.reports) and view.converged():
                    world = view.world_now()
                    keep = set(live)
                    for i in world.robot_ids():
                        if i not in keep:
                            world.remove_robot(i)
                    nodes = {}
                    for i in live:
                        rep = view.reports[i]
                        node = rep.plan or rep.node  # the model's own report where it has one
                        nodes[i] = node._replace(neighbors=tuple(j for j in node.neighbors if j in keep))
                    result = build_result(world, nodes, converged=True, rounds=view.last_change(),
                                          messages=0, bytes_sent=0, wall_s=0.0, transport="zenoh",
                                          totals=view.totals())  # fmt: skip
                    path = write_result(out, result)
                    print(f"result {json.dumps({'alive': len(live), 'result': str(path)})}", flush=True)
                    return 0
                wake.clear()
                timer = loop.call_later(0.25, wake.set)
                await wake.wait()
                timer.cancel()
            print(f"observe: {len(view.live())} robots alive, not {alive} and quiet, after {timeout:g} s",
                  file=sys.stderr)  # fmt: skip
            return 1
        finally:
            hub.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m deploy.observe.observer", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="where result.json goes")
    p.add_argument(
        "--alive", type=non_negative_int, required=True, metavar="N", help="wait for exactly N live robots"
    )
    add_swarm_arg(p)
    p.add_argument("--wait", type=seconds, default=60.0, metavar="S", help="give up after this long [s]")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    try:
        conf = config_from_args(args, "client")
        return asyncio.run(observe(conf, Keys(args.swarm), args.out, alive=args.alive, timeout=args.wait))
    except (TimeoutError, RuntimeError) as exc:
        print(f"observe: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
