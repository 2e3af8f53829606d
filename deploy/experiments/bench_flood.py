"""`python -m deploy.experiments.bench flood`: honest rounds per second while one robot's key floods.

A generated world (robots 0-5 alone in their processes, the rest packed in one), insecure, its router
with the rate limits every run's router has (deploy/hosts/security.py key_rate_limits) or, with
`--no-limits`, without them. After the swarm converged, the swarm's rounds per second are measured
for a few seconds, then while a client floods robot 3's state key with a valid state message as fast
as it can put (two threads), then after it stopped. One JSON line: the three rates and the flood's
puts per second. docs/security.md, "Floods", has the figures.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from agent.core.models import plan_model
from agent.core.types import SafetyClass, StateMessage
from agent.protocol.keys import Keys, batch_range, robot_id
from agent.protocol.messages import MessageError
from agent.protocol.report_batch import decode_report_batch, is_report_batch
from agent.protocol.reports import decode_report
from agent.zenoh.config import config_dict
from deploy.hosts.security import key_rate_limits
from deploy.launch.supervisor import Supervisor, free_port, python_argv
from sim_world.generated_worlds import generated_with_path

SWARM = "flood"
LONE = 6  # robots 0..LONE-1 alone in their processes; the flooder holds robot 3's key
FLOODED = 3


class _Top:
    """The highest round the swarm's reports have shown (updated on Zenoh's threads)."""

    def __init__(self, keys: Keys) -> None:
        self.keys, self.round = keys, 0

    def __call__(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        try:
            if key.startswith(self.keys.base + "/reports/"):
                if is_report_batch(payload):
                    self.round = max(self.round, decode_report_batch(payload, *batch_range(key)).round)
            else:
                rep = decode_report(payload, robot_id(key))
                if rep is not None:
                    self.round = max(self.round, rep.round)
        except (MessageError, ValueError):
            pass


def _rate(top: _Top, seconds: float) -> float:
    start = top.round
    time.sleep(seconds)
    return (top.round - start) / seconds


def _measure(endpoint: str, keys: Keys, window: float) -> dict[str, Any]:
    conf = zenoh.Config.from_json5(json.dumps(config_dict("client", connect=[endpoint])))
    with zenoh.open(conf) as session:
        top = _Top(keys)
        subs = [session.declare_subscriber(k, top) for k in (keys.report_all, keys.report_batch_all)]
        time.sleep(window)  # the first reports
        before = _rate(top, window)
        stop, sent = threading.Event(), [0, 0]
        payload = plan_model("paper").encode(
            StateMessage(round=10, cls=SafetyClass.S, cost=0.0, hops=0, seq=0)
        )

        def flood(k: int) -> None:
            with zenoh.open(conf) as flooder:
                pub = flooder.declare_publisher(keys.state(FLOODED))
                while not stop.is_set():
                    for _ in range(1000):
                        pub.put(payload)
                    sent[k] += 1000

        threads = [threading.Thread(target=flood, args=(k,)) for k in (0, 1)]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        try:
            during = _rate(top, 2 * window)
        finally:
            stop.set()
            for t in threads:
                t.join()
        puts = sum(sent) / (time.monotonic() - t0)
        after = _rate(top, window)
        del subs
    return {"rounds_per_s_before": before, "during": during, "after": after, "flood_puts_per_s": round(puts)}


async def _flood_run(n: int, limits: bool, window: float, out: Path) -> dict[str, Any]:
    keys = Keys(SWARM)
    scenario = out / "world.json"
    scenario.write_text(json.dumps(generated_with_path(n)))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    groups = [[i] for i in range(LONE)] + [list(range(LONE, n))]
    router = ["--listen", endpoint, "--stdin-eof-exit"]
    if limits:
        cfg = out / "router.json5"
        cfg.write_text(json.dumps({"downsampling": key_rate_limits(groups, keys)}))
        router += ["--cfg", str(cfg)]
    conn = ["--connect", endpoint, "--swarm", SWARM, "--stdin-eof-exit"]
    async with Supervisor(out / "logs") as sup:
        await sup.start("router", python_argv("deploy.cli", "router", *router))
        await sup.start("world", python_argv("deploy.cli", "world", str(scenario), *conn))
        agents = [
            python_argv(
                "deploy.cli", "agents", "--ids", f"{g[0]}-{g[-1]}", "--agents-per-process", str(len(g)), *conn
            )
            for g in groups
        ]
        for k, argv in enumerate(agents):
            await sup.start(f"agents-{k}", argv, timeout=180)
        await sup.start("monitor", python_argv("deploy.cli", "monitor", "--out", str(out / "mon"), *conn))
        measured = await asyncio.to_thread(_measure, endpoint, keys, window)
    return {"robots": n, "limits": limits, **measured}


def bench_flood(n: int, limits: bool, window: float) -> int:
    with tempfile.TemporaryDirectory(prefix="swarmpath-flood-") as tmp:
        print(json.dumps(asyncio.run(_flood_run(n, limits, window, Path(tmp)))), flush=True)
    return 0
