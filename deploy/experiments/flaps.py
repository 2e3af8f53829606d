"""How often next hops flap while the object is carried and robots make way, with and without damping.

    python -m deploy.experiments.flaps [--worlds fig5_simple fig6_complex] [--models NAME ...] [--noise 0.01]

Each world is carried in memory (`swarmpath run W --transport memory --carry`, robots making way) with
every cost model (or those of `--models`), under the scans' noise (sigma `--noise` [m]); a model whose node can keep a next hop
for several rounds (the paper's damping, `planner.next_hop_every`, reading note 11) runs once per
`--every`. A flap is a robot's next hop changing from one round to the next while the object moves
(its best route's next hop, for a model that plans several); the table gives flaps per robot per 100
rounds of transport, over the robots live in both rounds, with the outcome and travelled / planned.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from agent.core.models import model_names, model_of, plan_model
from deploy.launch.memory.carry import carry_memory
from deploy.launch.memory.lockstep import LockStep
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.transport.carried import Carrying
from sim_world.transport.spec import spec_of
from sim_world.world import World


class Flaps:
    """The watch of carry_memory: next-hop changes of the robots live in two rounds running."""

    def __init__(self) -> None:
        self.last: dict[int, int | None] | None = None
        self.changes = self.robot_rounds = self.rounds = 0

    def __call__(self, swarm: LockStep[Any], carrying: Carrying) -> None:
        best = model_of(swarm.mission).best
        hops = {rid: best(r).next_hop for rid, r in swarm.reports.items()}
        self.take(hops, moving=carrying.state is not None and not carrying.done)

    def take(self, hops: dict[int, int | None], *, moving: bool) -> None:
        """One round's next hops; counted against the previous round's while the object moves."""
        if moving and self.last is not None:
            both = hops.keys() & self.last.keys()
            self.changes += sum(hops[i] != self.last[i] for i in both)
            self.robot_rounds += len(both)
            self.rounds += 1
        self.last = hops if moving else None

    def per_100(self) -> float | None:
        return None if not self.robot_rounds else 100.0 * self.changes / self.robot_rounds


def run(name: str, model: str, every: int, noise: float) -> dict[str, Any]:
    doc = load_scenario(name).with_model(model).to_json()
    sensing = doc.get("sensing", {})
    doc["sensing"] = {**sensing, "scan": {**sensing.get("scan", {}), "noise": noise, "seed": 1}}
    if every > 1:
        doc["planner"] = {**doc.get("planner", {}), "next_hop_every": every}
    scn = parse_scenario(json.loads(json.dumps(doc)))
    flaps = Flaps()
    _, carrying = carry_memory(World(scn), scn.mission, spec_of(scn), events=scn.events, watch=flaps)
    block = carrying.block()
    return {
        "world": name,
        "model": model,
        "every": every,
        "flaps": flaps.per_100(),
        "rounds": flaps.rounds,
        "status": block["status"],
        "ratio": block.get("ratio"),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.experiments.flaps", description=__doc__.split("\n")[0])
    p.add_argument("--worlds", nargs="+", default=["fig5_simple", "fig6_complex"], help="shipped scenarios")
    p.add_argument("--noise", type=float, default=0.01, help="the scans' noise, sigma [m] (default 0.01)")
    p.add_argument("--every", type=int, nargs="+", default=[1, 3], help="next_hop_every values (default 1 3)")
    p.add_argument("--models", nargs="+", help="registered cost models (default: every one)")
    args = p.parse_args(argv)
    unknown = sorted(set(args.models or ()) - set(model_names()))
    if unknown:
        p.error(f"unknown cost model {unknown[0]!r} (known: {', '.join(model_names())})")
    if not 0.0 <= args.noise <= 0.1 or any(not 1 <= e <= 1000 for e in args.every):
        p.error("--noise must be within [0, 0.1] m and each --every within 1..1000")
    print(
        "| world | model | next_hop_every | flaps per robot per 100 rounds | rounds moving | outcome | travelled / planned |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in args.worlds:
        for model in args.models or model_names():
            for every in args.every if plan_model(model).damped_next_hop else [1]:
                r = run(name, model, every, args.noise)
                f = "-" if r["flaps"] is None else f"{r['flaps']:.2f}"
                ratio = "-" if r["ratio"] is None else f"{r['ratio']:.3f}"
                print(
                    f"| {name} | {model} | {every} | {f} | {r['rounds']} | {r['status']} | {ratio} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
