"""How many agent processes a swarm gets on this machine: `--agents-per-process auto|K` and `--force`.

A one-robot process costs memory and, above all, a share of the CPU: a few hundred of them on two
cores starve the router, the world service and the monitor until start-up queries time out, and even
a few dozen start far slower than one packed process hosting them all. So `auto` (the default) packs
the swarm into one process per core (never more processes than robots); `--agents-per-process 1`
still gives every robot its own process, as the demo does. A layout the machine cannot hold (an
explicit K asking for more processes than it carries, or a swarm bigger than its memory) is refused at
once, before anything starts, unless forced.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass

from agent.flags import MAX_ROBOTS, positive_seconds
from deploy.launch.supervisor import LaunchError

AUTO = "auto"
ONE_ROBOT_PROCESSES_PER_CORE = 100  # what two cores carry beside router, world and monitor: the demo
PROCESS_PSS_KB = 15_000  # [kB] measured proportional set size of one one-robot agent process
READY_TIMEOUT = 180.0  # [s] default of --ready-timeout
MEMORY_SHARE = 0.8  # of MemAvailable the agent processes may take; the rest for router, world, monitor
# [kB] what one more robot costs beside the processes' own: its share of a packed agent process, of the
# world service and of the monitor (`python -m deploy.bench zenoh`: the PSS of every process at
# convergence over the robots, rounded up; the runtime of the day sets it, so measure it again)
ROBOT_PSS_KB = 100


class TooManyProcesses(LaunchError):
    """An explicit --agents-per-process asks for more processes than this machine holds, or the swarm
    needs more memory than it has."""

    exit_status = 2  # bad input: refused before anything starts


@dataclass(frozen=True)
class Machine:
    cores: int
    mem_available_kb: int

    @property
    def max_processes(self) -> int:
        """The agent processes this machine holds: the CPU bound or the memory bound, the lower."""
        by_cpu = ONE_ROBOT_PROCESSES_PER_CORE * self.cores
        by_memory = self.memory_kb // PROCESS_PSS_KB
        return max(1, min(by_cpu, by_memory))

    @property
    def memory_kb(self) -> int:
        """[kB] what the agent processes may take of the available memory."""
        return int(MEMORY_SHARE * self.mem_available_kb)

    def describe(self) -> str:
        return (
            f"{self.max_processes} on {self.cores} cores and {self.mem_available_kb / 1e6:.1f} GB available "
            f"({ONE_ROBOT_PROCESSES_PER_CORE} per core, {PROCESS_PSS_KB // 1000} MB each)"
        )


def this_machine() -> Machine:
    cores = os.cpu_count() or 1
    try:
        with open("/proc/meminfo") as f:
            fields = dict(line.split(":", 1) for line in f if ":" in line)
        mem_kb = int(fields["MemAvailable"].split()[0])
    except (OSError, KeyError, ValueError):  # not Linux: assume memory is not what binds
        mem_kb = PROCESS_PSS_KB * ONE_ROBOT_PROCESSES_PER_CORE * cores
    return Machine(cores, mem_kb)


@dataclass(frozen=True)
class Layout:
    per_process: int  # robots per agent process
    processes: int
    reason: str  # what was chosen and why, for the start-up line

    def describe(self, robots: int) -> str:
        if self.per_process == 1:
            return f"starting {robots} agents in {self.processes} processes, one robot each ({self.reason})"
        return (
            f"starting {robots} agents in {self.processes} processes of up to {self.per_process} robots "
            f"({self.reason})"
        )


def per_process_arg(text: str) -> int | None:
    """--agents-per-process: `auto` (None) or a positive number of robots."""
    if text == AUTO:
        return None
    if not text.isdigit() or not 1 <= int(text) <= MAX_ROBOTS:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {AUTO} or a whole number in 1..{MAX_ROBOTS}")
    return int(text)


def needed_kb(robots: int, processes: int) -> int:
    """[kB] the memory a swarm of `robots` in `processes` agent processes takes, by the measured sizes."""
    return processes * PROCESS_PSS_KB + robots * ROBOT_PSS_KB


def choose_layout(robots: int, per_process: int | None, machine: Machine, *, force: bool = False) -> Layout:
    """The agent processes for `robots` robots; per_process None is `auto`. TooManyProcesses if the
    layout needs more processes or memory than the machine holds and force is not set."""
    robots = max(1, robots)
    if per_process is None:
        k = math.ceil(robots / min(robots, machine.cores))
        layout = Layout(k, math.ceil(robots / k), f"--agents-per-process {AUTO}: one process per core")
    else:
        processes = math.ceil(robots / per_process)
        if processes > machine.max_processes and not force:
            raise TooManyProcesses(
                f"--agents-per-process {per_process} would start {processes} agent processes; this machine "
                f"holds {machine.describe()}: use --agents-per-process {AUTO} or at least "
                f"{math.ceil(robots / machine.max_processes)}, or --force"
            )
        layout = Layout(per_process, processes, f"--agents-per-process {per_process}")
    need = needed_kb(robots, layout.processes)
    if need > machine.memory_kb and not force:
        fits = max(0, (machine.memory_kb - layout.processes * PROCESS_PSS_KB) // ROBOT_PSS_KB)
        raise TooManyProcesses(
            f"{robots} robots in {layout.processes} agent processes need about {need / 1e6:.1f} GB "
            f"({ROBOT_PSS_KB} kB per robot, {PROCESS_PSS_KB // 1000} MB per process); this machine has "
            f"{machine.memory_kb / 1e6:.1f} GB for them ({MEMORY_SHARE:.0%} of what is available): run at "
            f"most {fits} robots here, or --force"
        )
    return layout


def add_layout_args(parser: argparse.ArgumentParser, *, ready_timeout: float) -> None:
    """The flags of every command that starts a swarm's agent processes on this host."""
    parser.add_argument(
        "--agents-per-process",
        type=per_process_arg,
        default=None,
        metavar="K",
        help=f"robots per agent process (default {AUTO}: one process per core; 1: one process per robot, "
        f"while this machine holds them, {ONE_ROBOT_PROCESSES_PER_CORE} per core and "
        f"{PROCESS_PSS_KB // 1000} MB each)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="start the processes --agents-per-process asks for even if this machine cannot hold them "
        "(processes or memory)",
    )
    parser.add_argument(
        "--ready-timeout",
        type=positive_seconds,
        default=ready_timeout,
        metavar="S",
        help=f"give each process this long to say it is ready, then end the run [s] (default {ready_timeout:g})",
    )
