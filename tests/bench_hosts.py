"""Benchmark (not a test): a swarm on three network-namespace hosts versus the same swarm on one host.

    sudo .venv/bin/python tests/bench_hosts.py [--robots 1000] [--per-process 500,250] [--repeat 1]
        [--with-path]

Both layouts run `swarmpath host` from an inventory over mTLS with the routers' access control, in
namespaces of their own (tests/netns.py: created here, always deleted): "three" is host a (router,
world, monitor) + hosts b and c (a router and half the robots each); "one" is a single host running
router, world, monitor and every robot. The world is sim_world.generated_worlds.generated_scenario(N),
or with --with-path generated_with_path(N) (issue 27's worlds: start and goal in opposite corners).
Printed, one JSON line per run: convergence time after the start as the monitor measures it (wall_s),
the time from launch to result, rounds, the reference tree's hop depth, messages, and whether
result.json equals the reference planner's tree (`sim_world.outputs.verify`, as `swarmpath run
--verify` judges it); then
one table, a row per layout (agent processes x robots) with the one-host and three-host times and their
ratio. Exit status 1 if a run did not converge or does not match the reference.
All namespace hosts share this machine's cores: the comparison is the cost of the routers and links
(TLS, router-to-router forwarding), not the gain of more machines.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

from netns import NetnsLab, sweep_stale, unavailable_reason

HEAD = """
swarm = "bench"
robot_count = {n}
[security]
mode = "tls"
cert_dir = "certs"
[zenoh]
lease_ms = 4000
accept_pending = 1000
[world]
host = "a"
scenario = "./world.json"
[monitor]
host = "a"
"""


def inventory(layout: str, lab: NetnsLab, n: int, per: int) -> str:
    if layout == "one":
        return HEAD.format(n=n) + (
            f'[[hosts]]\nname = "a"\naddress = "{lab.address(0)}"\nrobots = "0-{n - 1}"\n'
            f"agents_per_process = {per}\n"
        )
    half = n // 2
    text = HEAD.format(n=n) + f'[[hosts]]\nname = "a"\naddress = "{lab.address(0)}"\n'
    for k, (name, lo, hi) in enumerate((("b", 0, half - 1), ("c", half, n - 1)), start=1):
        text += (
            f'[[hosts]]\nname = "{name}"\naddress = "{lab.address(k)}"\nconnect = ["a"]\n'
            f'robots = "{lo}-{hi}"\nagents_per_process = {per}\n'
        )
    return text


def run(layout: str, n: int, per: int, root: Path, timeout: float | None, seed: int, with_path: bool) -> dict:
    from deploy.hosts.certs import issue_for_inventory
    from deploy.hosts.inventory import load_inventory
    from sim_world.generated_worlds import generated_scenario, generated_with_path
    from sim_world.reference.truth import truth_of
    from sim_world.scenario import parse_scenario
    from sim_world.world import World

    scenario = (generated_with_path if with_path else generated_scenario)(n, seed)
    hosts = ["a"] if layout == "one" else ["a", "b", "c"]
    with NetnsLab(len(hosts)) as lab:
        (root / "world.json").write_text(json.dumps(scenario))
        (root / "inventory.toml").write_text(inventory(layout, lab, n, per))
        inv = load_inventory(root / "inventory.toml")
        issue_for_inventory(inv, root / "certs")
        t0 = time.monotonic()
        procs = {
            h: lab.run_in(
                k,
                [
                    sys.executable,
                    "-m",
                    "deploy.cli",
                    "host",
                    "--inventory",
                    str(root / "inventory.toml"),
                    "--name",
                    h,
                    "--out",
                    str(root / h),
                    "--max-wait",
                    "300",
                    *(["--timeout", str(timeout)] if timeout is not None else []),
                ],
                stderr=None,
            )
            for k, h in enumerate(hosts)
        }
        summary = None
        assert procs["a"].stdout is not None
        for line in procs["a"].stdout:
            if line.startswith("result "):
                summary = json.loads(line.partition(" ")[2])
                break
        total = time.monotonic() - t0
        for p in procs.values():
            lab.stop(p)
    if summary is None:
        return {"layout": layout, "robots": n, "agent_processes": -(-n // per), "error": "no result"}
    result = json.loads((root / "a" / "result.json").read_text())
    s = parse_scenario(scenario)
    world = World(s)
    problems, ref = truth_of(s.cost).problems(result, world, None)
    return {
        "layout": layout,
        "robots": n,
        "agent_processes": -(-n // per),
        "sync_timeout_s": timeout if timeout is not None else "host default",
        "seed": seed,
        "converged": summary["converged"],
        "wall_s": round(summary["wall_s"], 3),
        "launch_to_result_s": round(total, 1),
        "rounds": summary["rounds"],
        "hop_depth": ref.hop_depth,
        "messages": summary["messages"],
        "matches_reference": problems == [],
        "mismatches": len(problems),
    }


def ok(row: dict) -> bool:
    return bool(row.get("converged") and row.get("matches_reference"))


HEADER = (
    "| robots | agent processes | one host wall_s | three hosts wall_s | three / one "
    "| launch to result (one / three) | every run converged and matches the reference |\n"
    "| --- | --- | --- | --- | --- | --- | --- |"
)


def table(rows: list[dict]) -> str:
    """One line per layout, one host against three: the median of the converged runs of each (the machine
    is shared, so a repeated run smooths another job's load)."""
    out = [HEADER]
    for n, procs in sorted({(r["robots"], r["agent_processes"]) for r in rows}):
        mine = [r for r in rows if (r["robots"], r["agent_processes"]) == (n, procs)]
        med = {}
        for lay in ("one", "three"):
            good = [r for r in mine if r["layout"] == lay and ok(r)]
            if good:
                med[lay] = (median(r["wall_s"] for r in good), median(r["launch_to_result_s"] for r in good))
        wall = [f"{med[lay][0]:.2f} s" if lay in med else "failed" for lay in ("one", "three")]
        ratio = f"{med['three'][0] / med['one'][0]:.2f}" if len(med) == 2 else "-"
        launch = " / ".join(f"{med[lay][1]:.1f} s" if lay in med else "-" for lay in ("one", "three"))
        every = "yes" if all(ok(r) for r in mine) else "no"
        out.append(
            f"| {n:,} | {procs} x {-(-n // procs)} | {wall[0]} | {wall[1]} | {ratio} | {launch} | {every} |"
        )
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument(
        "--per-process", default="500,250", help="robots per agent process, one layout each (comma-separated)"
    )
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="agents' silence timeout [s] (default: swarmpath host's, 0.01 s per robot of the process)",
    )
    ap.add_argument("--layouts", default="three,one")
    ap.add_argument(
        "--with-path",
        action="store_true",
        help="generated_with_path(N) (issue 27's worlds) instead of generated_scenario(N)",
    )
    ap.add_argument(
        "--seed",
        type=int,
        default=2,
        help="world seed (2: one connected component at 1,000 robots; seed 1 "
        "leaves 8 robots apart, whose rounds run ahead and keep the monitor from calling it quiet)",
    )
    args = ap.parse_args()
    reason = unavailable_reason()
    if reason:
        print(f"bench_hosts: {reason}", file=sys.stderr)
        return 2
    sweep_stale()
    rows = []
    for _ in range(args.repeat):
        for per in (int(p) for p in args.per_process.split(",")):
            for layout in args.layouts.split(","):
                with tempfile.TemporaryDirectory(prefix=f"bench-{layout}-") as d:
                    rows.append(
                        run(layout, args.robots, per, Path(d), args.timeout, args.seed, args.with_path)
                    )
                print(json.dumps(rows[-1]), flush=True)
    print(table(rows), flush=True)
    return 0 if all(ok(r) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
