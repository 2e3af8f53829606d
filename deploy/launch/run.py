"""`swarmpath run` and `swarmpath demo`: plan on one scenario, write the result and the picture, verify.

A run first clears what an earlier run left in its folder (sim_world.result.clear_outputs), so that
whatever it leaves there is its own; a run that fails writes a result.json that says so.

The scenario's `cost.model` chooses the planner; `--model NAME` overrides it for either
transport, and `--carry` plans with the registry's CARRY_MODEL where neither names one
(deploy/launch/model_choice.py). A Zenoh run of another model than the file's serves
DIR/model-scenario.json, the scenario with that model, so that the world service, the agents and the
monitor all plan the same one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.core.models import plan_model, rogue_refusal
from deploy.launch.credentials import forget_run
from deploy.launch.model_choice import planned
from deploy.launch.phases import Phases
from deploy.launch.witness_scan import witness_scan
from sim_world import resolution
from sim_world.events import event_from_record, has_rogues
from sim_world.json_text import with_last_key
from sim_world.modes import SHARED_FILE, write_private
from sim_world.outputs import finish, summary, verify
from sim_world.result import FAILED, RESULT_NAME, clear_outputs, failed_result, write_atomically, write_result
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.world import World
from sim_world.world_ops import OPS, apply_op

if TYPE_CHECKING:
    from deploy.launch.memory.lockstep import Outcome

# A Zenoh run's scenario under --model, in the run's folder: every run removes an earlier run's.
SCENARIO_NAME = "model-scenario.json"

VIEW_PERIOD = 0.05  # [s] a round lasts at least this long with --view (unless --period says): watchable
INSECURE_WARNING = (
    "swarmpath: WARNING: --insecure: plain tcp, no certificates, nothing signed: any process on this "
    "machine can join this run, forge any robot's state, kill robots and change the world"
)


def run_command(args: argparse.Namespace) -> int:
    phases = Phases()
    with phases.timed("parse"):
        given = load_scenario(args.scenario)
        scenario, choice = planned(given, getattr(args, "model", None), getattr(args, "carry", False))
        scenario, scanned = witness_scan(scenario, _speaks_alone(args, scenario))
        # another model, the carry's damping or a witness scan: the world serves this one
        overridden = scenario != given
    for note in (choice.note, scanned):
        if note is not None:
            print(f"swarmpath: {note}", flush=True)
    rogue = rogue_refusal(plan_model(scenario.cost.model)) if has_rogues(scenario.events) else None
    if rogue is not None:
        print(f"swarmpath: {rogue}", file=sys.stderr)
        return 2
    world = World(scenario)  # a Zenoh run's world is the world service's: this one only judges it
    if resolution.refused(world, getattr(args, "allow_unresolvable", False), "swarmpath"):
        return 2
    if getattr(args, "sensors", "world") == "ros" and args.transport != "zenoh":
        print(
            "swarmpath: --sensors ros needs the zenoh transport: the agents read ROS 2 topics",
            file=sys.stderr,
        )
        return 2
    carry = getattr(args, "carry", False)
    if carry:
        from deploy.launch.carry import refusal as carry_refusal

        refused = carry_refusal(args, scenario)
        if refused is not None:
            print(f"swarmpath: {refused}", file=sys.stderr)
            return 2
    if args.transport == "zenoh":
        refusal = _layout_refusal(args, scenario)
        if refusal is not None:  # refused at once: nothing started, the folder as it was
            return refusal
    mcap: Path | None = getattr(args, "mcap", None)
    if mcap is not None:
        from deploy.ros.mcap import TargetError, check_target

        try:
            check_target(mcap)
        except TargetError as exc:
            print(f"swarmpath: {exc}", file=sys.stderr)
            return 2
    clear_outputs(args.out)
    if mcap is not None and mcap.resolve().is_relative_to(args.out.resolve()):
        mcap.unlink(missing_ok=True)  # in the run's folder, like the rest of it: only this run's stays
    (args.out / SCENARIO_NAME).unlink(missing_ok=True)
    if args.transport == "zenoh":
        scenario_arg = args.scenario
        if overridden:
            args.out.mkdir(parents=True, exist_ok=True)
            scenario_arg = args.out / SCENARIO_NAME
            write_private(scenario_arg, json.dumps(scenario.to_json(), indent=1))
        status = _run_zenoh(args, scenario_arg, scenario, world, phases)
        if mcap is not None and (args.out / "result.json").exists():
            status = max(status, _export(args.out, mcap, args.round_time))
        return status
    forget_run(args.out)
    if carry:
        from deploy.launch.carry import run_carry

        with _failure_written(args.out, world, "memory"):
            status = run_carry(args, scenario, world, phases)
        return status
    recorder = None
    if mcap is not None:
        from deploy.ros.mcap import LiveRecorder

        recorder = LiveRecorder(mcap, world, args.round_time)
    from deploy.launch.memory.lockstep import run_memory  # the memory transport's runner only

    with _failure_written(args.out, world, "memory"):
        with phases.timed("world up"):
            world.neighbors()  # the world's sensing, which the runner would compute as it builds
        try:
            outcome = run_memory(
                world,
                scenario.mission,
                events=scenario.events,
                max_rounds=args.max_rounds,
                watch=recorder.watch if recorder else None,
            )
        except BaseException:
            if recorder is not None:
                recorder.recording.abort()
            raise
    phases.add("ready", outcome.ready_s)
    phases.add("converged", outcome.wall_s - outcome.ready_s)
    if recorder is not None:
        recorder.finish(world, outcome.reports, outcome.rounds)
    with phases.timed("converged"):  # the rounds, and the result assembled from the robots' reports
        result = outcome.result(world)
    if not result["converged"]:
        result["reason"] = _unsettled(outcome, args.max_rounds)
    res_path, png = finish(result, world, args.out, phases.seconds)
    print(summary(result))
    print(f"wrote {res_path} and {png}" + (f"; recorded {mcap}" if mcap else ""))
    ok = result["converged"]
    if args.verify:
        with phases.timed("verify"):
            ok = verify(result, world, reference=outcome.reference) and ok
    _keep_phases(args.out, result, phases)
    return 0 if ok else 1


def world_as_left(world: World, scenario: Scenario, result: dict[str, Any], out: Path) -> World:
    """The world the run's world service ended with, for --verify: its journal's op records applied
    (the events, what `inject` changed by hand, the robots' moves making way: none of them is in the
    scenario file); without a journal, the world after the scenario's events."""
    from sim_world.service import JOURNAL_FILE  # the service's module imports zenoh

    journal = out / "state" / JOURNAL_FILE  # deploy/launch/swarm.py gives the world OUT/state
    if not journal.exists():
        for ev in scenario.events if result.get("events") else ():
            ev.apply(world)
        return world
    for line in journal.read_text().splitlines()[1:]:  # after its header
        try:
            record = json.loads(line)
        except ValueError:
            continue  # a last line cut short by a crash: the service's replay ignores it too
        if isinstance(record, dict) and record.get("op") in OPS:
            apply_op(world, record)
    return world


def _keep_phases(out: Path, result: dict[str, Any], phases: Phases, text: bytes | None = None) -> None:
    """Print the phases' line and write result.json again with them (`phases`): verify and the
    pictures come after its first writing, which a run that fails in either still leaves. `text`:
    result.json's text as read (`result` parsed from it), to which they are spliced on."""
    print(phases.line())
    if text is not None and "phases" not in result:
        with contextlib.suppress(ValueError):  # else written whole, below
            data = with_last_key(text, "phases", phases.record())
            write_atomically(out / RESULT_NAME, lambda f: f.write(data), SHARED_FILE)
            return
    write_result(out, {**result, "phases": phases.record()})


def _export(out: Path, mcap: Path, round_s: float) -> int:
    """A Zenoh run's recording, from its folder once it ended: the monitor's timeline is what an
    observer of that run saw (deploy/ros/frames.py)."""
    from deploy.ros.mcap import export_command

    return export_command(argparse.Namespace(dir=out, mcap=mcap, round_time=round_s))


def _speaks_alone(args: argparse.Namespace, scenario: Scenario) -> bool:
    """Does a robot of this run speak alone on its own key: a rogue event's liar, or a layout of
    one-robot processes?"""
    if has_rogues(scenario.events):
        return True
    if args.transport != "zenoh":
        return False
    from deploy.launch import swarm
    from deploy.launch.layout import choose_layout
    from deploy.launch.supervisor import LaunchError

    try:
        layout = choose_layout(
            len(scenario.robots), args.agents_per_process, swarm.this_machine(), force=True
        )
    except LaunchError:  # refused below, with its line
        return False
    return layout.per_process == 1


def _layout_refusal(args: argparse.Namespace, scenario: Scenario) -> int | None:
    """The exit status of a layout this machine cannot hold (its one line printed), else None."""
    from deploy.launch import swarm
    from deploy.launch.layout import choose_layout
    from deploy.launch.supervisor import LaunchError

    try:
        choose_layout(len(scenario.robots), args.agents_per_process, swarm.this_machine(), force=args.force)
    except LaunchError as exc:
        print(f"swarmpath: {exc}", file=sys.stderr)
        return exc.exit_status
    return None


def _unsettled(outcome: Outcome, max_rounds: int | None) -> str:
    if outcome.mismatches:
        return (
            f"the swarm settled on another tree than its model's reference: {len(outcome.mismatches)} "
            f"states differ, first {outcome.mismatches[0]}"
        )
    limit = f"--max-rounds {max_rounds}" if max_rounds is not None else "the round limit"
    late = [e for e in outcome.events if not e["converged"] and not e.get("cut_short")]
    if late:
        return f"{len(late)} of {len(outcome.events)} events did not settle within {limit}"
    return f"the swarm did not settle within {limit}"


def _failure(exc: BaseException) -> str:
    """Why a launch failed, in one line: the first line of its first failure (a group of them, as a
    TaskGroup raises, counts the rest)."""
    leaves = _leaves(exc)
    first = leaves[0]
    if isinstance(first, KeyboardInterrupt):
        return "the run was interrupted"
    text = next(iter(str(first).splitlines()), "")
    # The supervisor's exceptions are written for the user; anything else is named by its type.
    told = any(c.__module__ == "deploy.launch.supervisor" for c in type(first).__mro__)
    line = text if told else f"{type(first).__name__}: {text}".removesuffix(": ")
    return line + (f" (and {len(leaves) - 1} more)" if len(leaves) > 1 else "")


def _leaves(exc: BaseException) -> list[BaseException]:
    if isinstance(exc, BaseExceptionGroup):
        return [leaf for e in exc.exceptions for leaf in _leaves(e)]
    return [exc]


def _run_zenoh(
    args: argparse.Namespace, scenario_arg: str | Path, scenario: Scenario, world: World, phases: Phases
) -> int:
    import asyncio

    from deploy.launch.progress import Progress
    from deploy.launch.rogue import rogue_ids
    from deploy.launch.supervisor import LaunchError
    from deploy.launch.swarm import SwarmOptions, added_ids, run_swarm

    opts = SwarmOptions(
        agents_per_process=args.agents_per_process,
        force=args.force,
        ready_timeout=args.ready_timeout,
        period=args.period or (VIEW_PERIOD if getattr(args, "view", False) else 0.0),
        timeout=args.timeout,
        repeat=args.repeat,
        max_wait=args.max_wait,
        swarm=args.swarm,
        session_per_agent=args.session_per_agent,
        view=getattr(args, "view", False),
        keep_up=getattr(args, "view", False),
        insecure=args.insecure,
        sensors=getattr(args, "sensors", "world"),
        carry=getattr(args, "carry", False),
        **({} if args.nice is None else {"nice": args.nice}),
    )
    if opts.insecure:
        print(INSECURE_WARNING, file=sys.stderr, flush=True)
    ids = list(range(len(scenario.robots)))
    progress = Progress(len(scenario.robots))
    early = EarlyReference(scenario if args.verify and not scenario.events else None)

    def on_progress(kind: str, data: dict[str, Any]) -> None:
        if kind == "converged":
            early.start()
        progress(kind, data)

    try:
        with _failure_written(args.out, world, "zenoh"):  # what the monitor, if it ran, could not say
            run = asyncio.run(
                run_swarm(
                    str(scenario_arg),
                    ids,
                    args.out,
                    opts,
                    added=added_ids(scenario.events, len(ids)),
                    rogues=rogue_ids(scenario.events),
                    on_progress=on_progress,
                    parsed=scenario,  # scenario_arg's: the file given, or the one written from it
                )
            )
    except LaunchError as exc:
        print(f"swarmpath: {exc}", file=sys.stderr)
        return exc.exit_status
    finally:
        progress.close()
    result = run.result
    if result is None:
        reason = f"the monitor exited with status {run.exit_status} before it wrote a result"
        write_result(args.out, failed_result(world, reason, transport="zenoh"))
        print(f"swarmpath: the monitor wrote no result (logs in {args.out / 'logs'})", file=sys.stderr)
        return 1
    print(summary(result))
    print(
        f"zenoh: {run.processes} agent processes ready {run.startup_s:.1f} s after launch; "
        f"{'converged' if result['converged'] else 'ended'} {result['wall_s']:.2f} s after the start"
        # the last change of the tree: the monitor's quiet rounds after it are in the converged time
        + (f" (final tree at {run.monitor['final_s']:.2f} s)" if "final_s" in run.monitor else "")
        + "; "
        + _refusals(result["totals"])
    )
    for ev in result.get("events", []):
        print(
            f"event {event_from_record(ev).describe()}: fired at round {ev['fired_round']}, "
            + (f"the agents it ends gone by round {ev['gone_round']}, " if "gone_round" in ev else "")
            + (
                f"not settled when the next fired at its round (last change {ev['reconverged_round']}), "
                if ev.get("cut_short")
                else f"settled at round {ev['reconverged_round']}, "
            )
            + f"path cost {ev['path_cost']}"
        )
    if "carried" in result:
        from deploy.launch.carry import carried_line

        print(carried_line(result["carried"]))
    print(f"wrote {args.out / 'result.json'} and {args.out / 'network.png'}")
    for phase, seconds in run.phases.items():
        phases.add(phase, seconds)
    if "pictures_s" in run.monitor:
        phases.add("pictures", float(run.monitor["pictures_s"]))
    ok = result["converged"] and result.get("carried", {"status": "arrived"})["status"] == "arrived"
    if args.verify:
        with phases.timed("verify"):
            before = world.version
            left = world_as_left(world, scenario, result, args.out)
            ok = verify(result, left, reference=early.take() if left.version == before else None) and ok
    _keep_phases(args.out, result, phases, run.result_text)
    return 0 if ok else 1


class EarlyReference:
    """--verify's reference planned on the world of the scenario (None: none) in a thread from the
    monitor's "converged" on: the agents end then, and while the monitor builds the result and draws
    it on one core, the plan takes the other (seconds at 100,000 robots). take() is the plan, or None
    if it was never started or failed (then verify plans it)."""

    def __init__(self, scenario: Scenario | None) -> None:
        self._scenario = scenario
        self._thread: threading.Thread | None = None
        self._planned: Any = None

    def start(self) -> None:
        if self._scenario is None or self._thread is not None:
            return
        scenario = self._scenario

        def plan() -> None:
            from sim_world.reference.truth import truth_of

            with contextlib.suppress(Exception):  # verify plans it again, and says what is wrong
                self._planned = truth_of(scenario.cost).plan(World(scenario))

        self._thread = threading.Thread(target=plan, name="reference", daemon=True)
        self._thread.start()

    def take(self) -> Any:
        if self._thread is None:
            return None
        self._thread.join()
        return self._planned


def _refusals(totals: dict[str, Any]) -> str:
    """What the robots and the monitor refused, by reason."""

    def by_reason(counts: dict[str, int]) -> str:
        return f" ({', '.join(f'{why} {n}' for why, n in counts.items())})" if counts else ""

    refused = totals.get("refused_reports", {})
    return (
        f"{totals.get('bad', 0)} bad messages counted{by_reason(totals.get('bad_reasons', {}))}, "
        f"{sum(refused.values())} reports refused{by_reason(refused)}"
    )


@contextlib.contextmanager
def _failure_written(out: Path, world: World, transport: str) -> Iterator[None]:
    """If the block raises, out/result.json says the run failed and why; the exception goes on."""
    try:
        yield
    except BaseException as exc:
        write_result(out, failed_result(world, _failure(exc), transport=transport))
        raise


def demo_command(args: argparse.Namespace) -> int:
    """The embedded demo: deploy/launch/demo.py's scenario, one Zenoh agent process per robot, verified."""
    import json

    from deploy.launch.demo import demo_scenario
    from deploy.launch.layout import READY_TIMEOUT

    phases = Phases()
    with phases.timed("parse"):
        scenario, scanned = witness_scan(parse_scenario(demo_scenario()), alone=True)  # one process each
    if scanned is not None:
        print(f"swarmpath: {scanned}", flush=True)
    clear_outputs(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "scenario.json"
    write_private(path, json.dumps(scenario.to_json(), indent=1))
    demo_args = argparse.Namespace(
        out=args.out,
        transport="zenoh",
        verify=True,
        agents_per_process=1,
        force=False,
        ready_timeout=READY_TIMEOUT,
        period=0.0,
        timeout=None,
        repeat=0.5,
        max_wait=120.0,
        swarm="demo",
        session_per_agent=False,
        nice=None,
        insecure=False,
    )
    import time

    t0 = time.perf_counter()
    status = _run_zenoh(demo_args, str(path), scenario, World(scenario), phases)
    result = (
        json.loads((args.out / "result.json").read_text()) if (args.out / "result.json").exists() else None
    )
    if result is not None and result["status"] != FAILED:
        print(
            f"demo: {len(scenario.robots)} robots, one process each: rounds {result['rounds']}, "
            f"psi {result['psi']:.3f}, gamma {result['path_gamma']:.2f}, "
            f"convergence {result['wall_s']:.2f} s, total {time.perf_counter() - t0:.1f} s wall; "
            f"picture: {args.out / 'network.png'}"
        )
    return status
