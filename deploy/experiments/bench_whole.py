"""`python -m deploy.bench whole`: issue 27's table, the whole command beside the floor's, in one run.

For each size, in turn: the floor (../shared/bench/floor.py WORLD --procs 2, or floor_lone.py WORLD for
the one-process-per-robot rows) and `swarmpath run WORLD --out DIR --verify --force` (with
`--agents-per-process 1` for those rows), each a whole process timed from outside, on the same
generated world (`generated_with_path(N)`). The floors are programs beside the checkout, run and
compared with, never copied. Rows alternate floor, swarmpath, floor, swarmpath... with --repeat, so
that the ratios are taken in the same minutes of a shared machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

HEADER = (
    "| robots | layout | floor converged [s] | swarmpath converged [s] | ratio | floor whole command [s] "
    "| swarmpath ready [s] | swarmpath whole command [s] | ratio | rounds / hop depth | reference |\n"
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
)

HELP = """\
Columns: floor converged is the floor's final_s (its last robot's last change after its start);
swarmpath converged is result.json's wall_s (the monitor's judgement after the start); floor whole
command and swarmpath whole command are the processes' wall times from outside; swarmpath ready is
parse + world up + ready of result.json's phases (launch until every agent process was ready); ratio
is swarmpath over the floor; rounds / hop depth and reference are what `--verify` printed."""


@dataclass(frozen=True)
class Row:
    robots: int
    lone: bool  # one agent process per robot
    floor_final: float | None
    floor_whole: float | None
    conv: float | None
    ready: float | None
    whole: float
    rounds: str
    verdict: str

    def cells(self) -> str:
        def f(x: float | None, digits: int = 2) -> str:
            return "-" if x is None else f"{x:.{digits}f}"

        def ratio(a: float | None, b: float | None) -> str:
            return "-" if a is None or not b else f"{a / b:.1f}x"

        layout = "one process per robot" if self.lone else "packed (auto)"
        return (
            f"| {self.robots:,} | {layout} | {f(self.floor_final, 3)} | {f(self.conv)} | "
            f"{ratio(self.conv, self.floor_final)} | {f(self.floor_whole, 1)} | {f(self.ready, 1)} | "
            f"{f(self.whole, 1)} | {ratio(self.whole, self.floor_whole)} | {self.rounds} | {self.verdict} |"
        )


def _timed(argv: list[str], timeout: float, log: Path) -> tuple[int, float, str]:
    """Exit status, wall seconds and stdout of one whole process (stderr to `log`)."""
    t0 = time.perf_counter()
    with log.open("w") as err:
        try:
            proc = subprocess.run(
                argv, stdout=subprocess.PIPE, stderr=err, text=True, timeout=timeout, check=False
            )
        except subprocess.TimeoutExpired:
            return -1, time.perf_counter() - t0, ""
    return proc.returncode, time.perf_counter() - t0, proc.stdout


def _floor(
    floor_dir: Path, world: Path, lone: bool, timeout: float, log: Path
) -> tuple[float | None, float | None]:
    prog = floor_dir / ("floor_lone.py" if lone else "floor.py")
    if not prog.is_file():
        return None, None
    argv = [
        sys.executable,
        str(prog),
        str(world),
        *([] if lone else ["--procs", str(min(2, os.cpu_count() or 1))]),
    ]
    status, wall, out = _timed(argv, timeout, log)
    try:
        line: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return None, None
    return (float(line["final_s"]) if status == 0 and line.get("match", True) else None), wall


def _swarmpath(
    world: Path, out: Path, lone: bool, timeout: float, log: Path
) -> tuple[float, dict[str, Any] | None, str, str]:
    argv = [sys.executable, "-m", "deploy.cli", "run", str(world), "--out", str(out), "--verify", "--force",
            "--swarm", f"whole{os.getpid()}", *(["--agents-per-process", "1"] if lone else [])]  # fmt: skip
    status, wall, stdout = _timed(argv, timeout, log)
    result = None
    if (out / "result.json").is_file():
        result = json.loads((out / "result.json").read_text())
    verdict = "match" if status == 0 and "verify: all" in stdout else f"exit {status}"
    rounds = next(
        (ln.removeprefix("verify: rounds ") for ln in stdout.splitlines() if ln.startswith("verify: rounds")),
        "-",
    )
    return wall, result, verdict, rounds.replace(", reference tree hop depth ", " / ")


def bench_whole(
    sizes: list[int], per_robot: list[int], floor_dir: Path, out: Path, repeat: int, timeout: float
) -> int:
    """Print issue 27's table: each size `repeat` times, floor then swarmpath; the exit status is 1 if a
    run did not match its reference."""
    from sim_world.generated_worlds import generated_with_path

    out.mkdir(parents=True, exist_ok=True)
    print(HELP)
    if not (floor_dir / "floor.py").is_file():
        print(f"floor: not run: no {floor_dir / 'floor.py'}")
    print(HEADER, flush=True)
    status = 0
    for n, lone in [(n, True) for n in per_robot] + [(n, False) for n in sizes]:
        world = out / f"generated-{n}.json"
        if not world.is_file():
            world.write_text(json.dumps(generated_with_path(n)))
        for k in range(repeat):
            tag = f"{n}-{'lone' if lone else 'auto'}-{k}"
            final, fwhole = _floor(floor_dir, world, lone, timeout, out / f"floor-{tag}.log")
            wall, result, verdict, rounds = _swarmpath(
                world, out / tag, lone, timeout, out / f"run-{tag}.log"
            )
            phases = (result or {}).get("phases") or {}
            ready = None
            if phases.get("ready") is not None:
                ready = sum(phases.get(p) or 0.0 for p in ("parse", "world_up", "ready"))
            conv = None if result is None or not result.get("converged") else float(result["wall_s"])
            status |= verdict != "match"
            print(Row(n, lone, final, fwhole, conv, ready, wall, rounds, verdict).cells(), flush=True)
    return status
