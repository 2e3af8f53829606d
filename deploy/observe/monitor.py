"""`swarmpath monitor --connect ENDPOINT --out DIR`: observe a swarm, decide convergence, write results.

The monitor is an observer, not a robot (deploy/observe/view.py holds what it sees): it waits for
the world service's token, subscribes to every report/<id>, reports/<lo>-<hi> (a packed process's
reports together) and alive/<id> token and reads
world/truth, the ground truth it needs to place the robots' own-frame reports in the global frame.
Unless told otherwise it also starts the swarm (world/admin/start) once every robot of the world is
alive. Converged (sim_world/convergence.py): every live robot has reported on its current reading
and has run QUIET_ROUNDS rounds past the last round in which any robot's cost or next hop changed.
It then writes DIR/result.json and DIR/network.png like the in-memory runner and exits 0 (1 if it
gave up: the result then says "not converged" and why). It clears an earlier run's files from DIR
when it starts (not the event snapshots of a run whose events it resumes), and if stopped before
the swarm converged it writes a "failed" result (docs/result-format.md, "The run's folder").

With --events it fires the scenario's events (deploy/observe/faults.py EventRunner); started again
against a world that fired some already, it resumes after them.

With --progress json it prints machine-readable lines on stdout (`ready`, `progress {...}`,
`result {...}`), which `swarmpath run` turns into its progress display.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import os
import stat
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from agent.flags import positive_seconds, seconds
from agent.lifecycle import (
    add_stdin_eof_exit_arg,
    settle_garbage_collector,
    starting_garbage_collector,
    stop_event,
)
from agent.protocol.keys import Keys, add_swarm_arg
from agent.protocol.messages import MessageError
from agent.zenoh.config import add_zenoh_args, config_from_args
from agent.zenoh.hub import Hub
from sim_world import world_client
from sim_world.events import Rogue, RogueStop, cut_short

ROGUE_LINES = (Rogue.action, RogueStop.action)  # lines for the launcher (deploy/launch/rogue.py)
PROGRESS_GAP = 0.25  # [s] between two progress events, at the least
# Work beside the judge's look (a progress event; a timeline record, deploy/observe/timeline.py) waits
# this many times its own CPU before it is done again: at most a ninth of the monitor's CPU each.
SIDE_SHARE = 8.0

if TYPE_CHECKING:  # the view loads the world model: every swarmpath command builds this parser
    from deploy.observe.carrier import Carrier
    from deploy.observe.view import SwarmView


@contextlib.asynccontextmanager
async def _waking_on(stop: asyncio.Event, wake: asyncio.Event) -> AsyncIterator[None]:
    """For the block's duration, set `wake` as soon as `stop` is; the relay ends with the block."""

    async def relay() -> None:
        await stop.wait()
        wake.set()

    task = asyncio.get_running_loop().create_task(relay())
    try:
        yield
    finally:
        task.cancel()
        await asyncio.wait([task])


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
    carry: bool = False,
    roster: Path | None = None,
) -> int:
    from deploy.observe.view import SwarmView, watch
    from sim_world.result import FAILED, clear_outputs, write_result

    loop = asyncio.get_running_loop()
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    if out is not None:  # a run that fails from here on leaves no earlier run's result beside its own
        clear_outputs(out, logs=not _logging_into(out / "logs"), events=False)

    def emit(kind: str, data: dict[str, Any]) -> None:
        if progress == "json":
            print(f"{kind} {json.dumps(data)}", flush=True)
        elif kind == "progress":
            print(
                f"monitor: {data['alive']}/{data['robots']} alive, round {data['round']}, "
                f"{data['settled']} settled, {data['unresolved']} unresolved, path cost {data['path_cost']}",
                file=sys.stderr,
                flush=True,
            )

    # Imported before the world is asked: a launcher starts the monitor beside the world service, and
    # these imports (the plotting library among them, not while a busy swarm waits for the result) run
    # while the world loads its scenario.
    import sim_world.plot  # noqa: F401
    from deploy.observe.faults import EventRunner

    starting_garbage_collector()  # the world, its graph and the view: nearly all live through the run
    from deploy.observe.timeline import Timeline  # what `swarmpath view --replay` plays

    wake = asyncio.Event()
    with zenoh.open(conf) as session:
        hub = Hub(session, loop)
        try:
            async with _waking_on(stop, wake):
                view = SwarmView(await _truth(hub, keys, world_wait))
                # A monitor started again resumes the events where the world says they stand.
                events = list(view.world.scenario.events) if run_events else []
                runner = EventRunner(events, fired=view.truth.get("fired", []))
                if out is not None and runner.next_index == 0:  # else they are this run's, from before
                    clear_outputs(out, logs=False)
                refresh = asyncio.Event()
                watch(hub, keys, view, wake, refresh)
                if roster is not None:  # reports held against the robots' signed state
                    _check_state(hub, keys, view, wake, roster)
                # The world's links now, while the agents start: the judge's first look needs them, and
                # for thousands of robots they take seconds that the swarm would spend waiting.
                view.components()
                timeline = Timeline(out, view, loop.time()) if out is not None else None
                carrier = _carrier(view) if carry else None
                settle_garbage_collector()
                print("ready monitor", flush=True)
                # Started again in the middle of an event: its changes the world saw come back on
                # world/events like any; robots it adds now need agents, as after fire_next.
                added = await runner.resume(hub, keys, view, loop.time())
                if added:
                    emit("spawn", {"ids": added})

                t_open = loop.time()
                t0 = loop.time() if view.truth["started"] else None
                if t0 is None:  # it starts them: every robot's rounds count from 0 now
                    view.pace.seed(0, t_open)
                last_emit, emit_gap = 0.0, PROGRESS_GAP
                from deploy.observe.patience import Patience

                patience = Patience(max_wait)  # from the start, the last event, the object's progress
                while not stop.is_set():
                    wake.clear()  # what comes in from here on is news for the next look
                    now, cpu0 = loop.time(), time.thread_time()
                    asked = 0.0  # [s] of this thread's CPU while the look waited on the world (others' work)
                    aside = 0.0  # [s] of its CPU on work that paces itself (the progress event, the timeline)
                    if refresh.is_set():
                        refresh.clear()
                        view.set_truth(await _truth(hub, keys, world_wait))
                        asked = time.thread_time() - cpu0
                        if t0 is None and view.truth["started"]:
                            t0 = now
                    if t0 is None and start:
                        everyone = len(view.live()) == len(view.world.robot_ids())
                        if everyone or now - t_open > start_timeout:
                            await world_client.ask(hub, keys.admin("start"), "start")
                            t0 = loop.time()
                            emit("started", {"alive": len(view.live()), "waited_s": round(t0 - t_open, 3)})
                    if t0 is not None and patience.since is None:
                        patience.start(t0)
                    runner.resend_loss(hub, keys, view)
                    runner.follow(view)
                    if carrier is not None and t0 is not None and not carrier.done:
                        from deploy.observe.carrier import tell_world

                        told = carrier.tick(view.converged(runner.floor) and runner.current is None, now)
                        if told is not None:
                            c_ask = time.thread_time()
                            await tell_world(hub, keys, told)
                            asked += time.thread_time() - c_ask
                        if carrier.moved:
                            patience.progress(now)
                        if _carrying(carrier):  # the object waits while the tree re-forms under it
                            patience.tree_changed(view.last_change_at)
                    if timeline is not None:
                        c_side = time.thread_time()
                        timeline.note(view, now)
                        aside += time.thread_time() - c_side
                    if now - last_emit > emit_gap:
                        last_emit, c_side = now, time.thread_time()
                        emit("progress", {"t": round(now - (t0 or now), 3), **view.status()})
                        took = time.thread_time() - c_side
                        aside += took
                        emit_gap = max(PROGRESS_GAP, SIDE_SHARE * took)
                    if (
                        t0 is not None
                        and runner.current is not None
                        and _carrying(carrier)
                        and runner.pending
                        and runner.pending[0].round is not None
                        and runner.due(view)
                    ):  # robots making way may keep the swarm from settling till the object arrives:
                        # an event given a round fires at it, the one before recorded as it stands
                        runner.close_current(view, view.converged(runner.floor), out)
                        cut_short(runner.records[-1])
                        emit("event", runner.records[-1])
                    if t0 is not None and (
                        (view.converged(runner.floor) and runner.settled_ok(view, now))
                        or (runner.current is None and runner.due(view) and _carrying(carrier)
                            and runner.pending[0].round is not None)
                    ):  # fmt: skip
                        if runner.current is not None:
                            runner.close_current(view, True, out)
                            emit("event", runner.records[-1])
                        if runner.done and (carrier is None or carrier.done):
                            carried = None if carrier is None else carrier.carrying.block()
                            return _finish(
                                view,
                                out,
                                True,
                                loop.time() - t0,
                                emit,
                                progress,
                                runner.records,
                                t0,
                                carried=carried,
                            )
                        if runner.due(view):
                            added = await runner.fire_next(hub, keys, view, now, out)
                            if added:  # the launcher starts agents for them
                                emit("spawn", {"ids": added})
                                if progress == "text":
                                    print(f"monitor: start agents for robots {added}", file=sys.stderr)
                            fired = runner.fired_event()
                            if fired.action in ROGUE_LINES:  # the launcher starts or stops the liar
                                emit(fired.action, fired.to_json())
                                if progress == "text":
                                    print(f"monitor: {fired.describe()}", file=sys.stderr)
                            view.set_truth(await _truth(hub, keys, world_wait))
                            patience.event(loop.time())
                            continue
                    if t0 is not None and patience.expired(now):
                        reason = _give_up(view, runner.floor, patience.reason())
                        runner.close_current(view, False, out)
                        carried = None if carrier is None else carrier.carrying.block()
                        return _finish(
                            view,
                            out,
                            False,
                            now - t0,
                            emit,
                            progress,
                            runner.records,
                            t0,
                            reason=reason,
                            carried=carried,
                        )
                    # Evaluate at most every 10 ms, however many reports arrive, and spend at most a fifth
                    # of the CPU on it: for thousands of robots one look at every report takes
                    # milliseconds, and the monitor shares the cores with the swarm it watches. Its own
                    # CPU, not the wall clock: on cores the swarm keeps busy a look of 5 ms took 38, and
                    # the pause after it 170 ms, past the swarm's convergence. What ran while it waited
                    # on the world (the object's pose told, its truth read) is not the look's either, nor
                    # the work that paces itself: a timeline record of 10,000 robots costs about 30 ms,
                    # and counted here it held back the judge's next look by four times that.
                    # News that came during the look or the pause is looked at next, at once.
                    await asyncio.sleep(max(0.01, 4.0 * (time.thread_time() - cpu0 - asked - aside)))
                    if not wake.is_set():
                        timer = loop.call_later(0.25, wake.set)
                        await wake.wait()
                        timer.cancel()
                if out is not None:  # whoever stopped us may write a better reason over it
                    stopped = "the monitor was stopped before the swarm converged"
                    write_result(out, view.result(converged=False, wall_s=0.0, status=FAILED, reason=stopped))
                return 1
        finally:
            hub.close()


def _check_state(hub: Hub, keys: Keys, view: SwarmView, wake: asyncio.Event, roster: Path) -> None:
    from deploy.observe.signed.state import state_check, watch_state

    try:
        view.check = state_check(view, roster)
    except (OSError, ValueError) as exc:
        raise RuntimeError(f"--roster {roster}: cannot read the roster ({exc})") from None
    if view.check is not None:
        watch_state(hub, keys, view, wake)


def _carrying(carrier: Carrier | None) -> bool:
    """Is the object on its way (set off, not yet arrived or stopped)?"""
    return carrier is not None and carrier.carrying.state is not None and not carrier.done


def _carrier(view: SwarmView) -> Carrier:
    from deploy.observe.carrier import Carrier
    from sim_world.transport.spec import spec_of

    return Carrier(view, spec_of(view.scenario))


def _logging_into(logs: Path) -> bool:
    """Is this process's stderr one of the logs in `logs`? Then a launcher is writing that folder for
    this run and it stays; otherwise what is there is an earlier run's."""
    try:
        err = os.fstat(sys.stderr.fileno())
    except (OSError, ValueError):
        return False
    if not stat.S_ISREG(err.st_mode):
        return False
    for log in logs.glob("*.log"):
        with contextlib.suppress(OSError):
            if os.path.samestat(err, log.stat()):
                return True
    return False


def _give_up(view: SwarmView, floor: int, waited: str) -> str:
    """Print why the swarm has not settled, robot by robot; return the reason in one line."""
    blockers = view.blockers(floor)
    unresolved = view.unresolved_live()
    for why in blockers[:20]:
        print(f"monitor: not settled: {why}", file=sys.stderr, flush=True)
    if unresolved:
        shown = " ".join(map(str, unresolved[:20])) + (" ..." if len(unresolved) > 20 else "")
        print(
            f"monitor: unresolved (their full report did not reach the monitor): {shown}",
            file=sys.stderr,
            flush=True,
        )
    return f"the monitor gave up {waited}: {len(blockers)} robots not settled" + (
        f", {len(unresolved)} unresolved" if unresolved else ""
    )


async def _truth(hub: Hub, keys: Keys, wait: float) -> dict[str, Any]:
    """world/truth, waiting up to `wait` seconds [s] while the world service is not there (not up
    yet, or restarting: it comes back with its journal) or its answer is lost."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait
    while True:
        await world_client.wait_world(hub, keys, max(0.0, deadline - loop.time()))
        try:
            return await world_client.truth(hub, keys, timeout=max(1.0, min(10.0, deadline - loop.time())))
        except (TimeoutError, MessageError) as exc:
            if loop.time() >= deadline:
                raise RuntimeError(str(exc)) from None
            await asyncio.sleep(0.2)  # a token back before its queryables' routes: no answer at once


def _finish(
    view: SwarmView,
    out: Path | None,
    converged: bool,
    wall_s: float,
    emit: Callable[[str, dict[str, Any]], None],
    progress: str,
    events: list[dict[str, Any]] | None = None,
    t0: float | None = None,
    *,
    reason: str | None = None,
    carried: dict[str, Any] | None = None,
) -> int:
    from sim_world.result import CONVERGED, NOT_CONVERGED

    totals = view.totals()
    settled = converged  # the swarm's; the result's is not where an event did not settle
    if events and converged:
        unsettled = [e for e in events if not e["converged"] and not e.get("cut_short")]
        if unsettled:
            settled, reason = False, f"{len(unsettled)} of {len(events)} events did not settle"
    outcome = {
        "converged": settled,
        "status": CONVERGED if settled else NOT_CONVERGED,
        "reason": reason,
        "wall_s": wall_s,
        "rounds": view.last_change(),
        **totals,
    }
    if t0 is not None:  # the final tree stood from its last change; wall_s adds the quiet rounds
        outcome["final_s"] = round(max(0.0, view.last_change_at - t0), 3)
    # Said before the result is built (the robots' rows in global coordinates, the path, its carry):
    # a launcher ends the agents at this line, and at 100,000 robots they would spend the seconds
    # that takes running rounds nobody needs, on the cores the result is built on.
    emit("converged" if converged else "gave_up", outcome)
    from sim_world.outputs import finish, summary

    # The robots' reports live to the end: frozen, the result's hundred thousand rows are not traced
    # through them each time the collector looks (half the time of building the rows).
    gc.freeze()
    result = view.result(converged=settled, wall_s=wall_s, reason=reason, totals=totals)
    if carried is not None:
        result["carried"] = carried
    if events:
        result["events"] = events
    files: dict[str, Any] = {}
    if out is not None:
        timings: dict[str, float] = {}
        res_path, png = finish(result, view.world, out, timings)
        files = {"result": str(res_path), "png": str(png), "pictures_s": round(timings["pictures"], 3)}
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
        type=seconds,
        default=120.0,
        metavar="S",
        help="start the swarm after this long even if not every robot is alive [s] (default 120)",
    )
    parser.add_argument(
        "--max-wait",
        type=positive_seconds,
        default=300.0,
        metavar="S",
        help="give up this long [s] after the start, the last event fired, or (--carry) the carried "
        "object's last progress (it moved, or the tree changed while it was on its way)",
    )
    parser.add_argument(
        "--world-wait",
        type=positive_seconds,
        default=30.0,
        metavar="S",
        help="wait this long [s] for the world service (not up yet, or restarting) before giving up "
        "(default 30)",
    )
    parser.add_argument("--progress", choices=["text", "json"], default="text", help="progress output")
    parser.add_argument(
        "--events",
        action="store_true",
        help="fire the scenario's events in order, each once the swarm settled after the previous one",
    )
    parser.add_argument(
        "--carry",
        action="store_true",
        help="once the swarm settles, carry the object along the tree (docs/transport.md) and tell the "
        "world each pose; result.json gets its `carried` block",
    )
    parser.add_argument(
        "--roster",
        type=Path,
        default=None,
        metavar="FILE",
        help="the run's signing roster (creds/roster.json; --run gives its own): hold every report "
        "against the robot's signed state and refuse those it contradicts (docs/security.md)",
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
                world_wait=args.world_wait,
                run_events=args.events,
                carry=args.carry,
                roster=args.roster,
            )
        )
    except KeyboardInterrupt:
        return 130
    except (TimeoutError, RuntimeError) as exc:
        print(f"monitor: {exc}", file=sys.stderr)
        return 1
