"""The plain progress log (stdout not a terminal): informative lines, no ticker of repeats."""

from __future__ import annotations

import io

import deploy.launch.progress as progress_mod
from deploy.launch.progress import Progress


def status(rnd: int, alive: int = 10, settled: int = 0, cost=None, unresolved: int = 0) -> dict:
    return {"round": rnd, "alive": alive, "robots": 10, "settled": settled, "path_cost": cost,
            "unresolved": unresolved}  # fmt: skip


def test_plain_progress_says_who_is_there_before_the_start_and_never_repeats_a_line(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: clock[0])
    out = io.StringIO()
    p = Progress(10, out, live=False)
    for t, kind, data in [
        (0.0, "agents_ready", {"ready": 1, "processes": 4}),
        (2.5, "progress", status(-1, alive=3)),
        (5.0, "progress", status(-1, alive=3)),  # nothing new: no line
        (7.5, "progress", status(-1, alive=10)),
        (8.0, "progress", status(2, settled=1)),  # under 2 s after the last line: no line
        (10.0, "progress", status(4, settled=10, cost=1.5)),
        (12.0, "progress", status(5, settled=9, cost=1.5, unresolved=2)),
    ]:
        clock[0] = t
        p(kind, data)
    assert out.getvalue().splitlines() == [
        "agent processes ready: 1/4",
        "waiting for the swarm: 3/10 robots alive",
        "waiting for the swarm: 10/10 robots alive",
        "round 4: 10/10 robots settled, path cost 1.500",
        "round 5: 9/10 robots settled, 2 unresolved, path cost 1.500",
    ]


def test_a_thousand_processes_getting_ready_make_a_line_every_two_seconds_not_a_thousand(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: clock[0])
    out = io.StringIO()
    p = Progress(1000, out, live=False)
    for k in range(1, 1001):
        clock[0] = k * 0.005  # [s] 1,000 processes ready within 5 s (the launcher then says "all ... ready")
        p("agents_ready", {"ready": k, "processes": 1000})
    assert out.getvalue().splitlines() == [
        "agent processes ready: 1/1000",
        "agent processes ready: 401/1000",
        "agent processes ready: 801/1000",
    ]
