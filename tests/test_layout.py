"""deploy/launch/layout.py: how many agent processes a swarm gets, what is refused at once; and the
launcher's start-up lines."""

from __future__ import annotations

import argparse

import pytest

from deploy.launch.layout import (
    PROCESS_PSS_KB,
    ROBOT_PSS_KB,
    Machine,
    TooManyProcesses,
    choose_layout,
    needed_kb,
    per_process_arg,
)

TWO_CORES = Machine(cores=2, mem_available_kb=24_000_000)


def test_auto_packs_the_swarm_into_one_process_per_core():
    for robots, per_process in ((24, 12), (200, 100), (201, 101), (1000, 500), (100_000, 50_000)):
        layout = choose_layout(robots, None, TWO_CORES)
        assert (layout.per_process, layout.processes) == (per_process, 2)
        assert "one process per core" in layout.describe(robots)
    assert (choose_layout(1, None, TWO_CORES).per_process, choose_layout(1, None, TWO_CORES).processes) == (
        1,
        1,
    )
    eight = Machine(cores=8, mem_available_kb=24_000_000)
    assert choose_layout(3, None, eight).processes == 3  # never more processes than robots
    assert choose_layout(1000, None, eight).processes == 8


def test_one_process_per_robot_is_still_there_when_asked_for():
    layout = choose_layout(200, 1, TWO_CORES)  # the demo: 200 one-robot processes on two cores
    assert (layout.per_process, layout.processes) == (1, 200)
    assert "one robot each" in layout.describe(200)
    assert choose_layout(500, 25, TWO_CORES).processes == 20  # an explicit K the machine holds
    small_memory = Machine(cores=2, mem_available_kb=1_500_000)  # 80 processes of 15 MB in 80 % of it
    assert small_memory.max_processes == 80 and choose_layout(100, None, small_memory).processes == 2


def test_an_explicit_layout_the_machine_cannot_hold_is_refused_unless_forced():
    with pytest.raises(TooManyProcesses) as refused:
        choose_layout(500, 1, TWO_CORES)
    text = str(refused.value)
    assert "\n" not in text and "--agents-per-process 1" in text and "500 agent processes" in text
    assert "holds 200" in text and "--force" in text and refused.value.exit_status == 2
    assert choose_layout(500, 1, TWO_CORES, force=True).processes == 500
    assert per_process_arg("auto") is None and per_process_arg("7") == 7
    for bad in ("0", "-3", "x", "1.5", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            per_process_arg(bad)


def test_a_swarm_bigger_than_the_memory_is_refused_in_one_line_that_says_how_many_fit():
    assert needed_kb(1000, 2) == 2 * PROCESS_PSS_KB + 1000 * ROBOT_PSS_KB
    small = Machine(cores=2, mem_available_kb=1_000_000)  # 800 MB for the agents
    fits = (800_000 - 2 * PROCESS_PSS_KB) // ROBOT_PSS_KB
    assert choose_layout(fits, None, small).processes == 2
    with pytest.raises(TooManyProcesses) as refused:
        choose_layout(fits + 1, None, small)
    text = str(refused.value)
    assert "\n" not in text and f"run at most {fits} robots here, or --force" in text, text
    assert f"{fits + 1} robots in 2 agent processes need about" in text and refused.value.exit_status == 2
    assert choose_layout(fits + 1, None, small, force=True).processes == 2


def test_a_long_start_up_says_how_far_it_is_every_few_seconds(monkeypatch):
    import asyncio
    import time

    from deploy.launch import swarm

    monkeypatch.setattr(swarm, "STARTUP_TICK", 0.01)
    notes: list[tuple[str, dict]] = []
    ready = [1]

    async def start_up() -> None:
        async with swarm._ticking(
            lambda kind, data: notes.append((kind, data)), time.perf_counter(), ready, 2
        ):
            await asyncio.sleep(0.1)

    asyncio.run(start_up())
    assert notes and all(kind == "phase" for kind, _ in notes)
    assert notes[0][1]["text"].startswith("waiting for agent processes: 1/2 ready after ")
    count = len(notes)
    asyncio.run(asyncio.sleep(0.05))
    assert len(notes) == count  # the ticker ended with the start-up


def test_a_ctrl_c_as_the_start_up_ends_still_ends_the_run():
    """A cancellation (Ctrl-C: asyncio.run cancels the main task) that comes while the ticker is
    being ended stays the launcher's: it once was taken for the ticker's own and swallowed, and a
    run interrupted just as its agents were ready went on to the end (exit 0, not 130)."""
    import asyncio
    import time

    from deploy.launch import swarm

    async def start_up() -> str:
        launcher = asyncio.current_task()
        assert launcher is not None
        async with swarm._ticking(lambda kind, data: None, time.perf_counter(), [0], 1):
            asyncio.get_running_loop().call_soon(launcher.cancel)  # lands while the ticker ends
        return "went on"

    with pytest.raises(asyncio.CancelledError):
        asyncio.run(start_up())
