"""The view in a real browser: Debian's headless chromium, driven over the DevTools protocol (a
WebSocket, with aiohttp's client), on a swarm run by `swarmpath run fig8_doors --view`.

Skipped when chromium is not installed (.ci/run installs it). With SWARMPATH_VIEW_FIGURE=FILE the
screenshot is also written there (docs/figures/view.png is made so).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import sys
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from deploy.web.browser import chromium, open_browser

pytestmark = [
    pytest.mark.zenoh,
    pytest.mark.slow,
    pytest.mark.skipif(chromium() is None, reason="no chromium (apt-get install chromium)"),
]
ROOT = Path(__file__).resolve().parent.parent


async def _run_with_view(out: Path) -> tuple[asyncio.subprocess.Process, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "deploy.cli", "run", "fig8_doors", "--out", str(out), "--view",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=ROOT,
    )  # fmt: skip
    assert proc.stdout is not None
    async with asyncio.timeout(120):
        while True:
            line = (await proc.stdout.readline()).decode()
            assert line, "swarmpath run ended before it printed the view's URL"
            if line.startswith("live view: "):
                return proc, line.split()[2]


def _same(page: dict[str, Any], result: dict[str, Any]) -> None:
    assert page["path"] == result["path"]
    assert page["path_cost"] == pytest.approx(result["path_cost"])
    assert page["psi"] == pytest.approx(result["psi"])
    assert page["path_gamma"] == pytest.approx(result["path_gamma"])
    assert page["doors"] == result["doors"]
    assert page["robots"] == len(result["robots"])


async def test_page_on_a_running_swarm(tmp_path: Path) -> None:
    out = tmp_path / "run"
    run, url = await _run_with_view(out)
    try:
        async with open_browser(tmp_path / "chromium") as page:
            await page.call("Page.enable")
            await page.call("Emulation.setDeviceMetricsOverride", width=1280, height=860, deviceScaleFactor=1,
                            mobile=False)  # fmt: skip
            await page.call("Page.navigate", url=url)
            await page.wait_for("window.swarmview && window.swarmview.pathDrawn", 120)
            assert "token" not in await page.eval("location.href")  # read once, then out of the address bar
            # the run ends its events (the door closes and opens again) and writes its result
            async with asyncio.timeout(120):
                while not (out / "result.json").exists():
                    await asyncio.sleep(0.2)
            result = json.loads((out / "result.json").read_text())
            assert result["converged"] and len(result["events"]) == 2
            expected = json.dumps(result["path"], separators=(",", ":"))
            await page.wait_for(
                f"JSON.stringify(window.swarmview.status.path) === {json.dumps(expected)}"
                " && window.swarmview.status.settled_all && window.swarmview.status.psi !== null",  # psi: once settled
                30,
            )
            status = await page.eval("window.swarmview.status")
            _same(status, result)
            async with aiohttp.ClientSession() as http, http.get(url.replace("/?", "/api/status?")) as r:
                _same(await r.json(), result)
            kinds = [e["kind"] for e in status["events"]]
            assert kinds.count("fired") >= 2 and "settled" in kinds

            # the page's door control: the upper door closes, the tree grows around it
            hops = await page.eval(
                "JSON.stringify([...window.swarmview.rows.values()].map(r => [r[0], r[3]]))"
            )
            await page.click_element("#door-upper")
            await page.wait_for("window.swarmview.status.doors.upper === true", 30)
            await page.wait_for(f"window.swarmview.status.path_cost > {result['path_cost'] + 0.1}", 60)
            await page.wait_for("window.swarmview.status.settled_all", 60)
            after = await page.eval(
                "JSON.stringify([...window.swarmview.rows.values()].map(r => [r[0], r[3]]))"
            )
            moved = {
                i for (i, a), (_, b) in zip(sorted(json.loads(hops)), sorted(json.loads(after))) if a != b
            }
            assert moved, "no robot changed its next hop after the door closed"
            await page.wait_for("document.querySelector('#msg').textContent === 'door upper closed'", 30)

            # hover and click a robot: its details
            async def click_robot(rid: int) -> None:
                box = await page.eval(
                    "(() => { const c = document.getElementById('canvas').getBoundingClientRect();"
                    f" const p = window.swarmview.pos.get({rid}); return [c.x + px(p[0]), c.y + py(p[1])]; }})()"
                )
                await page.click(*box)

            # kill a leaf of the tree from the page: it turns dead
            victim = await page.eval(
                "(() => { const s = window.swarmview, on = new Set(s.status.path);"
                " const hops = new Set([...s.rows.values()].map(r => r[3]));"
                " for (const id of s.rows.keys()) if (!on.has(id) && !hops.has(id)) return id; })()"
            )
            await click_robot(victim)
            await page.click_element("#kill")
            await page.wait_for(f"window.swarmview.dead.has({victim})", 30)
            # the page hears the robot gone (its liveliness) and the control's answer on two paths: either first
            await page.wait_for(f"document.querySelector('#msg').textContent === 'robot {victim} killed'", 30)
            await click_robot(result["start"])
            panel = "document.querySelector('#robot td:nth-child(2)')"
            await page.wait_for(f"{panel} && {panel}.textContent === '{result['start']}'", 10)
            text = await page.eval("document.getElementById('robot').innerText")
            assert "theta_d" in text and "next hop" in text and "neighbours" in text
            shot = tmp_path / "view.png"
            await page.screenshot(shot)
            assert shot.stat().st_size > 10_000
            figure = os.environ.get("SWARMPATH_VIEW_FIGURE")
            if figure:
                shutil.copyfile(shot, figure)
    finally:
        if run.returncode is None:
            # the run keeps the swarm up for the view until Ctrl-C, once it has said so
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(60):
                    while (line := await run.stdout.readline()) and b"Ctrl-C" not in line:
                        pass
            run.send_signal(signal.SIGINT)
        async with asyncio.timeout(30):
            rest, _ = await run.communicate()
    assert run.returncode == 0, rest.decode()
    assert b"wrote " in rest


def _big_timeline(folder: Path, n: int) -> int:
    """A recorded run of a generated world of n robots, made without a swarm: a breadth-first tree
    from the goal for a plan, then a few robots killed. Returns the number of robots."""
    from collections import deque

    from agent.core.types import NodeReport, SafetyClass
    from agent.protocol.messages import QUIET_ROUNDS
    from agent.protocol.reports import Report, Stats
    from deploy.observe.timeline import Timeline
    from deploy.observe.view import SwarmView
    from sim_world.generated_worlds import generated_with_path

    data = generated_with_path(n)
    truth = {"v": 1, "scenario": data, "ops": [], "version": 0, "sv": {}, "started": True, "epoch": 1,
             "loss": None, "fired": []}  # fmt: skip
    view = SwarmView(truth)
    nbrs = view.world.neighbors()
    goal = view.scenario.goal
    parent: dict[int, int | None] = {goal: None}
    hops = {goal: 0}
    todo = deque([goal])
    while todo:
        i = todo.popleft()
        for j in nbrs[i]:
            if j not in parent:
                parent[j], hops[j] = i, hops[i] + 1
                todo.append(j)
    timeline = Timeline(folder, view, 0.0)
    timeline.note(view, 0.0)  # before anybody reported
    stats = Stats(1, 0, 0, 1, 24, 0, 0, 0, 0, 0, 0, 0, 1.0, None)
    classes = (SafetyClass.S, SafetyClass.SM, SafetyClass.U)
    for i in view.world.robot_ids():
        cls = classes[0] if i in (goal, view.scenario.start) else classes[i % 3]
        node = NodeReport(i, 9, cls, 1.0 + i % 5, 0.5 if cls is SafetyClass.SM else None,
                          float(hops[i]) if i in hops else None, parent.get(i), hops.get(i), nbrs[i])  # fmt: skip
        view.reports[i] = Report(i, 9 + QUIET_ROUNDS, 9, 0, stats, node)
        view.alive.add(i)
    timeline.note(view, 1.0)
    for i in range(0, n, 97):
        if i not in (goal, view.scenario.start):
            view.alive.discard(i)
    timeline.note(view, 2.0)
    return len(view.world.robot_ids())


async def test_replay_page_of_ten_thousand_robots(tmp_path: Path) -> None:
    from deploy.web.replay import Replay
    from deploy.web.server import open_server

    robots = _big_timeline(tmp_path, 10_000)
    async with open_server(Replay(tmp_path)) as server, open_browser(tmp_path / "chromium") as page:
        await page.call("Page.enable")
        await page.call("Emulation.setDeviceMetricsOverride", width=1280, height=860, deviceScaleFactor=1,
                        mobile=False)  # fmt: skip
        await page.call("Page.navigate", url=server.url)
        await page.wait_for("window.swarmview && window.swarmview.at === 0 && window.swarmview.draws", 60)
        assert await page.eval("window.swarmview.pos.size") == robots
        assert await page.eval("window.swarmview.at") == 0 and not await page.eval(
            "window.swarmview.pathDrawn"
        )
        await page.click_element("#step")
        await page.wait_for("window.swarmview.at === 1 && window.swarmview.pathDrawn", 30)
        assert await page.eval("window.swarmview.rows.size") == robots
        await page.eval("(() => { const s = document.getElementById('slider'); s.value = 0;"
                        " s.dispatchEvent(new Event('input')); })()")  # fmt: skip
        await page.wait_for("window.swarmview.at === 0", 30)
        await page.click_element("#play")
        await page.wait_for("window.swarmview.at === 2 && window.swarmview.dead.size > 0", 30)
        assert await page.eval("window.swarmview.dead.size") < robots / 50  # every 97th robot killed
        # a frame of 10,000 robots: drawn again on a resize, timed by the page itself
        draws = await page.eval("window.swarmview.draws")
        for _ in range(5):
            await page.eval("window.dispatchEvent(new Event('resize'))")
            await page.wait_for(f"window.swarmview.draws > {draws}", 10)
            draws = await page.eval("window.swarmview.draws")
        ms = await page.eval("window.swarmview.drawMs")
        print(f"one frame of {robots} robots: {ms:.1f} ms")
        assert ms < 250  # ten frames a second on a loaded CI machine, with room
        await page.screenshot(tmp_path / "replay.png")
        shot = os.environ.get("SWARMPATH_VIEW_REPLAY_FIGURE")
        if shot:
            shutil.copyfile(tmp_path / "replay.png", shot)
