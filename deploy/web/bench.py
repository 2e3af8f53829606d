"""`python -m deploy.web.bench --robots 3000 --pairs 3`: what the live view costs the swarm it watches.

Runs one generated world (sim_world.generated_worlds.generated_with_path) in interleaved pairs: once
as `swarmpath run` does without the view, once with the view and a headless chromium page open on
it from the start (deploy/web/browser.py), which of the two goes first alternating from pair to pair.
Prints each run's converged time (result.json wall_s: from the start until the monitor judged the
swarm settled) and the median of the pairs' ratios.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from agent.flags import integer, positive_int


async def _one(
    path: Path, robots: int, out: Path, *, view: bool, profile: Path, browser_nice: int | None
) -> float:
    from deploy.launch.swarm import SwarmOptions, run_swarm
    from deploy.web.browser import open_browser

    url: asyncio.Future[str] = asyncio.get_running_loop().create_future()

    def note(kind: str, data: dict[str, object]) -> None:
        text = str(data.get("text", ""))
        if kind == "phase" and text.startswith("live view: ") and not url.done():
            url.set_result(text.split()[2])

    opts = SwarmOptions(view=view, swarm="benchview", max_wait=300.0, ready_timeout=600.0)
    run = asyncio.ensure_future(run_swarm(str(path), list(range(robots)), out, opts, on_progress=note))
    if view:
        either: list[asyncio.Future[Any]] = [run, url]
        await asyncio.wait(either, return_when=asyncio.FIRST_COMPLETED)
        if url.done() and browser_nice is not None:
            async with open_browser(profile, nice=browser_nice) as page:
                await page.call("Page.navigate", url=url.result())
                await asyncio.wait([run])
    result = (await run).result
    if result is None or not result["converged"]:
        raise RuntimeError(f"the run in {out} did not converge")
    wall: float = result["wall_s"]
    return wall


def main(argv: list[str] | None = None) -> int:
    from sim_world.generated_worlds import generated_with_path

    p = argparse.ArgumentParser(prog="python -m deploy.web.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", type=positive_int, default=3000)
    p.add_argument("--pairs", type=positive_int, default=3)
    p.add_argument(
        "--browser-nice",
        type=integer(0, 19),
        default=0,
        help="run the page's browser this much lower in priority",
    )
    p.add_argument("--no-browser", action="store_true", help="the view's server alone, no page open on it")
    args = p.parse_args(argv)
    browser_nice = None if args.no_browser else args.browser_nice
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = folder / "world.json"
        data = generated_with_path(args.robots)
        path.write_text(json.dumps(data))
        robots = len(data["robots"])
        ratios = []
        for k in range(args.pairs):
            times = {}
            for view in (k % 2 == 1, k % 2 == 0):  # the first run of a pair alternates
                out = folder / f"run-{k}-{'view' if view else 'plain'}"
                times[view] = asyncio.run(
                    _one(
                        path,
                        robots,
                        out,
                        view=view,
                        profile=folder / "chromium",
                        browser_nice=browser_nice,
                    )
                )
            ratios.append(times[True] / times[False])
            print(
                f"pair {k}: without the view {times[False]:.2f} s, with it {times[True]:.2f} s "
                f"(x{ratios[-1]:.3f})",
                flush=True,
            )
        print(
            f"{robots} robots, {args.pairs} pairs, browser {'none' if browser_nice is None else browser_nice}: "
            f"median ratio {statistics.median(ratios):.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
