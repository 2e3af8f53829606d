"""`swarmpath monitor --connect ENDPOINT --out DIR`: observe a swarm, decide convergence, write results.

The monitor is an observer, not a robot: it subscribes to every report/<id> and alive/<id> token and
reads world/truth, the ground truth it needs to place the robots' own-frame reports in the global
frame. Unless told otherwise it also starts the swarm (world/admin/start) once every robot of the world
is alive. Converged: every live robot has reported on its current reading and has run QUIET_ROUNDS
rounds past the last round in which any robot's cost or next hop changed. It then writes DIR/result.json
and DIR/network.png like the in-memory runner and exits 0 (1 if it gave up).

With --progress json it prints machine-readable lines on stdout (`ready`, `progress {...}`,
`result {...}`), which `swarmpath run` turns into its progress display.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
from pathlib import Path

import zenoh

from agent.hub import Hub
from agent.keys import Keys, add_swarm_arg, batch_range, robot_id
from agent.lifecycle import add_stdin_eof_exit_arg, stop_event
from agent.messages import QUIET_ROUNDS, MessageError, Report, decode_batch, decode_report, pack, unpack_map
from agent.zconfig import add_zenoh_args, config_from_args


class SwarmView:
    """What the observer knows: the world's ground truth, every robot's latest report and liveliness."""

    def __init__(self, truth: dict, quiet: int = QUIET_ROUNDS) -> None:
        from sim_world.service import world_from_truth

        self.quiet = quiet
        self.truth = truth
        self.world = world_from_truth(truth)
        self.reports: dict[int, Report] = {}
        self.alive: set[int] = set()
        self.bad_reports = 0
        self.unresolved_reports = 0  # short reports of a robot whose full report this view has not got
        self.last_report_at = 0.0
        self.last_change_at = 0.0  # [s, loop time] when a report last brought a change
        self._components: tuple = (None, [])

    def set_truth(self, truth: dict) -> None:
        from sim_world.service import world_from_truth

        self.truth = truth
        self.world = world_from_truth(truth)

    def on_report(self, rid: int, payload: bytes, now: float) -> None:
        """A report that came on robot rid's key (report/<rid>, or its entry in a batch). A malformed
        one, or one that names another robot, is counted in bad_reports and otherwise ignored; so is a
        short one whose full report this view has not got, in unresolved_reports."""
        prev = self.reports.get(rid)
        try:
            rep = decode_report(payload, rid, prev)
        except MessageError:
            self.bad_reports += 1
            return
        if rep is None:
            self.unresolved_reports += 1
            return
        if prev is None or rep.round >= prev.round:
            self.reports[rid] = rep
            self.last_report_at = now
            if prev is None or rep.changed != prev.changed:
                self.last_change_at = now  # the tree as it stands was complete from here on

    def on_alive(self, key: str, present: bool) -> None:
        try:
            rid = robot_id(key)
        except ValueError:
            return
        (self.alive.add if present else self.alive.discard)(rid)

    def live(self) -> list[int]:
        """Robots of the world whose agent holds a liveliness token."""
        return [i for i in self.world.robot_ids() if i in self.alive]

    def last_change(self) -> int:
        live = self.live()
        return max((self.reports[i].changed for i in live if i in self.reports), default=0)

    def components(self) -> list[list[int]]:
        """Connected groups of live robots. Rounds are counted per group: a robot that arrived alone,
        or a group cut off from the rest, keeps its own round numbers."""
        live = self.live()
        key = (self.truth.get("version"), tuple(live))
        if self._components[0] != key:
            nbrs = self.world.neighbors()
            alive, seen, groups = set(live), set(), []
            for i in live:
                if i in seen:
                    continue
                seen.add(i)
                group, todo = [], [i]
                while todo:
                    j = todo.pop()
                    group.append(j)
                    for k in nbrs.get(j, ()):
                        if k in alive and k not in seen:
                            seen.add(k)
                            todo.append(k)
                groups.append(group)
            self._components = (key, groups)
        return self._components[1]

    def converged(self, since: int = 0) -> bool:
        """Settled: see the module doc; `since` is a round before which nothing counts (an event),
        applied to each group of robots whose rounds have reached it."""
        live = self.live()
        if not live:
            return False
        sv = self.truth["sv"]
        reports = self.reports
        for group in self.components():
            reps = [reports.get(i) for i in group]
            if any(r is None for r in reps):
                return False
            last = max(r.changed for r in reps)
            if max(r.round for r in reps) >= since:
                last = max(last, since)
            for i, rep in zip(group, reps, strict=True):
                if rep.round < last + self.quiet:
                    return False
                if rep.sense_version is not None and rep.sense_version != sv.get(i):
                    return False
        return True

    def blockers(self, since: int = 0) -> list[str]:
        """Why converged(since) is False, robot by robot (for the log of a run that gave up)."""
        sv = self.truth["sv"]
        last = max(self.last_change(), since)
        out = []
        for i in self.live():
            rep = self.reports.get(i)
            if rep is None:
                out.append(f"robot {i}: no report")
            elif rep.round < last + self.quiet:
                out.append(f"robot {i}: round {rep.round} < {last} + {self.quiet}")
            elif rep.sense_version is not None and rep.sense_version != sv.get(i):
                out.append(f"robot {i}: reading version {rep.sense_version}, world {sv.get(i)}")
        return out

    def status(self) -> dict:
        live = self.live()
        reps = [self.reports[i] for i in live if i in self.reports]
        last = self.last_change()
        start = self.world.scenario.start
        path_cost = self.reports[start].node.cost if start in self.reports else None
        rounds = [r.round for r in reps]
        return {
            "robots": len(self.world.robot_ids()),
            "alive": len(live),
            "reported": len(reps),
            "round": max(rounds, default=-1),
            "min_round": min(rounds, default=-1),
            "last_change": last,
            "settled": sum(1 for r in reps if r.round - r.changed >= self.quiet),
            "reachable": sum(1 for r in reps if r.node.cost is not None),
            "path_cost": path_cost,
            "bad_messages": sum(r.stats.bad for r in reps) + self.bad_reports,
        }

    def totals(self) -> dict:
        reps = [self.reports[i] for i in self.live() if i in self.reports]
        st = [r.stats for r in reps]  # decode_report validated them: counts are ints >= 0
        medians = [s.round_ms for s in st if s.round_ms is not None]
        return {
            "messages": sum(s.received for s in st),
            "bytes": sum(s.bytes_received for s in st),
            "sent": sum(s.sent for s in st),
            "bad": sum(s.bad for s in st),
            "dropped_timeout": sum(s.dropped_timeout for s in st),
            "dropped_liveliness": sum(s.dropped_liveliness for s in st),
            "jumps": sum(s.jumps for s in st),
            "repeats": sum(s.repeats for s in st),
            "round_ms_median": round(statistics.median(medians), 3) if medians else None,
        }

    def result(self, *, converged: bool, wall_s: float) -> dict:
        from sim_world.result import build_result

        totals = self.totals()
        result = build_result(
            self.world,
            {i: r.node for i, r in self.reports.items() if i in set(self.world.robot_ids())},
            converged=converged,
            rounds=self.last_change(),
            messages=totals["messages"],
            bytes_sent=totals["bytes"],
            wall_s=wall_s,
            transport="zenoh",
        )
        return result


def watch(hub: Hub, keys: Keys, view: SwarmView, wake: asyncio.Event) -> None:
    """Feed every agent's reports and liveliness into `view`, waking `wake` on each."""
    loop = asyncio.get_running_loop()

    def on_report(item: tuple[str, bytes]) -> None:
        try:
            rid = robot_id(item[0])
        except ValueError:
            view.bad_reports += 1
            return
        view.on_report(rid, item[1], loop.time())
        wake.set()

    def on_alive(item: tuple[str, bool]) -> None:
        view.on_alive(*item)
        wake.set()

    def on_report_batch(item: tuple[str, bytes]) -> None:
        try:
            entries, refused = decode_batch(item[1], *batch_range(item[0]))
        except (MessageError, ValueError):
            view.bad_reports += 1
            return
        view.bad_reports += refused
        now = loop.time()
        for rid, payload in entries:
            view.on_report(rid, payload, now)
        wake.set()

    hub.subscribe_samples(keys.report_all, on_report)
    hub.subscribe_samples(keys.report_batch_all, on_report_batch)
    hub.subscribe_alive(keys.alive_all, on_alive)


async def _get_map(
    hub: Hub, key: str, what: str, payload: bytes | None = None, timeout: float = 10.0
) -> dict:
    for _key, ok, data in await hub.get(key, payload, timeout=timeout):
        if not ok:
            raise RuntimeError(f"{what}: {unpack_map(data, what).get('error', 'error reply')}")
        return unpack_map(data, what)
    raise TimeoutError(f"no answer on {key} (is the world service running?)")


async def monitor(
    conf: zenoh.Config,
    keys: Keys,
    out: Path | None,
    *,
    start: bool = True,
    start_timeout: float = 120.0,
    max_wait: float = 300.0,
    progress: str = "text",
    stdin_eof_exit: bool = False,
    world_wait: float = 30.0,
    run_events: bool = False,
) -> int:
    loop = asyncio.get_running_loop()
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)

    def emit(kind: str, data: dict) -> None:
        if progress == "json":
            print(f"{kind} {json.dumps(data)}", flush=True)
        elif kind == "progress":
            print(
                f"monitor: {data['alive']}/{data['robots']} alive, round {data['round']}, "
                f"{data['settled']} settled, path cost {data['path_cost']}",
                file=sys.stderr,
                flush=True,
            )

    wake = asyncio.Event()

    async def relay_stop() -> None:
        await stop.wait()
        wake.set()

    relay = asyncio.ensure_future(relay_stop())
    with zenoh.open(conf) as session:
        hub = Hub(session, loop)
        try:
            give_up = loop.time() + world_wait
            while True:
                try:
                    truth = await _get_map(hub, keys.truth, "truth", timeout=5.0)
                    break
                except TimeoutError:
                    if loop.time() > give_up:
                        raise
                    await asyncio.sleep(0.2)
            view = SwarmView(truth)
            from deploy.observe.faults import EventRunner

            runner = EventRunner(list(view.world.scenario.events) if run_events else [])
            import deploy.launch.run  # noqa: F401 - matplotlib & co. now, not while a busy swarm waits for us

            refresh = asyncio.Event()

            watch(hub, keys, view, wake)
            hub.subscribe(keys.events, lambda _payload: (refresh.set(), wake.set()))
            print("ready monitor", flush=True)

            t_open = loop.time()
            t0 = loop.time() if view.truth["started"] else None
            last_emit = 0.0
            t_phase = 0.0  # when the last event fired: max_wait counts from there
            while not stop.is_set():
                now = loop.time()
                if refresh.is_set():
                    refresh.clear()
                    view.set_truth(await _get_map(hub, keys.truth, "truth"))
                    if t0 is None and view.truth["started"]:
                        t0 = now
                if t0 is None and start:
                    everyone = len(view.live()) == len(view.world.robot_ids())
                    if everyone or now - t_open > start_timeout:
                        await _get_map(hub, keys.admin("start"), "start")
                        t0 = loop.time()
                        emit("started", {"alive": len(view.live()), "waited_s": round(t0 - t_open, 3)})
                if now - last_emit > 0.25:
                    last_emit = now
                    emit("progress", {"t": round(now - (t0 or now), 3), **view.status()})
                if t0 is not None and view.converged(runner.floor) and runner.settled_ok(view, now):
                    if runner.current is not None:
                        runner.close_current(view, True, out)
                        emit("event", runner.records[-1])
                    if runner.done:
                        return _finish(view, out, True, loop.time() - t0, emit, progress, runner.records, t0)
                    if runner.due(view):
                        added = await runner.fire_next(hub, keys, view, now, out)
                        if added:  # the launcher starts agents for them
                            emit("spawn", {"ids": added})
                            if progress == "text":
                                print(f"monitor: start agents for robots {added}", file=sys.stderr)
                        view.set_truth(await _get_map(hub, keys.truth, "truth"))
                        t_phase = loop.time()
                        continue
                if t0 is not None and now - max(t0, t_phase) > max_wait:
                    for why in view.blockers(runner.floor)[:20]:
                        print(f"monitor: not settled: {why}", file=sys.stderr, flush=True)
                    runner.close_current(view, False, out)
                    return _finish(view, out, False, now - t0, emit, progress, runner.records, t0)
                # Evaluate at most every 10 ms, however many reports arrive, and spend at most a fifth
                # of the time on it: for thousands of robots one look at every report takes
                # milliseconds, and the monitor shares the CPU with the swarm it watches.
                await asyncio.sleep(max(0.01, 4.0 * (loop.time() - now)))
                wake.clear()
                timer = loop.call_later(0.25, wake.set)
                await wake.wait()
                timer.cancel()
            return 1
        finally:
            relay.cancel()
            hub.close()


def _finish(
    view: SwarmView,
    out: Path | None,
    converged: bool,
    wall_s: float,
    emit,
    progress: str,
    events: list[dict] | None = None,
    t0: float | None = None,
) -> int:
    from deploy.launch.run import finish, summary

    result = view.result(converged=converged, wall_s=wall_s)
    if events:
        result["events"] = events
        result["converged"] = converged and all(e["converged"] for e in events)
    totals = view.totals()
    outcome = {"converged": converged, "wall_s": wall_s, "rounds": result["rounds"], **totals}
    if t0 is not None:  # the final tree stood from its last change; wall_s adds the quiet rounds
        outcome["final_s"] = round(max(0.0, view.last_change_at - t0), 3)
    emit("converged" if converged else "gave_up", outcome)  # a launcher may end the agents already
    files = {}
    if out is not None:
        res_path, png = finish(result, view.world, out)
        files = {"result": str(res_path), "png": str(png)}
    emit("result", {**outcome, **files})
    if progress == "text":
        print(summary(result), flush=True)
        if files:
            print(f"wrote {files['result']} and {files['png']}", flush=True)
    return 0 if converged else 1


def add_monitor_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="write result.json, network.png"
    )
    add_swarm_arg(parser)
    parser.add_argument("--no-start", action="store_true", help="only observe; never start the swarm")
    parser.add_argument(
        "--start-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="start the swarm after this long even if not every robot is alive [s] (default 120)",
    )
    parser.add_argument(
        "--max-wait", type=float, default=300.0, metavar="S", help="give up this long after the start [s]"
    )
    parser.add_argument("--progress", choices=["text", "json"], default="text", help="progress output")
    parser.add_argument(
        "--events",
        action="store_true",
        help="fire the scenario's events in order, each once the swarm settled after the previous one",
    )
    add_stdin_eof_exit_arg(parser)
    add_zenoh_args(parser)


def run_monitor(args: argparse.Namespace) -> int:
    try:
        return asyncio.run(
            monitor(
                config_from_args(args, "client"),
                Keys(args.swarm),
                args.out,
                start=not args.no_start,
                start_timeout=args.start_timeout,
                max_wait=args.max_wait,
                progress=args.progress,
                stdin_eof_exit=args.stdin_eof_exit,
                run_events=args.events,
            )
        )
    except KeyboardInterrupt:
        return 130
    except (TimeoutError, RuntimeError) as exc:
        print(f"monitor: {exc}", file=sys.stderr)
        return 1


def admin_request(conf: zenoh.Config, keys: Keys, op: str, args: dict, timeout: float = 10.0) -> dict:
    """One world/admin request from a plain (blocking) session, e.g. for scripts and tests."""
    with zenoh.open(conf) as session:
        replies = list(session.get(keys.admin(op), payload=pack({"v": 1, **args}), timeout=timeout))
    for reply in replies:
        if reply.ok is not None:
            return unpack_map(reply.ok.payload.to_bytes(), "admin")
        raise RuntimeError(unpack_map(reply.err.payload.to_bytes(), "admin").get("error"))
    raise TimeoutError(f"no answer on {keys.admin(op)}")
