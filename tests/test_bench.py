"""`python -m deploy.bench zenoh`: its runs and flags, what it reads from /proc, and one tiny row end to end."""

from __future__ import annotations

import json
import os

import pytest

from deploy.experiments import bench
from deploy.experiments.bench import DEFAULT_FLOOR, _runs
from deploy.experiments.bench_zenoh import (
    HEADER,
    ZenohBench,
    bench_zenoh,
    cpu_seconds,
    floor_unavailable,
    proc_kb,
)


def test_sizes_take_the_default_packing_unless_processes_are_given():
    assert _runs("1000, 3000,10000") == [(1000, None), (3000, None), (10000, None)]
    assert _runs("3000:2,100000") == [(3000, 1500), (100000, None)]
    assert _runs("10:3") == [(10, 4)]  # robots per process, rounded up: 3 processes
    assert _runs("100,300", per_robot=True) == [(100, 1), (300, 1)]
    assert _runs("") == [] and _runs("", per_robot=True) == []
    for bad in ("x", "0", "-5", "10:0", "10:x", "1.5"):
        with pytest.raises(ValueError, match="bad run"):
            _runs(bad)
    with pytest.raises(ValueError, match="expected robots, e.g. 300"):
        _runs("300:2", per_robot=True)  # one process per robot takes no process count


def test_zenoh_flags(monkeypatch, capsys):
    seen = {}

    def fake(runs, how):
        seen.update(runs=runs, how=how)
        return 0

    monkeypatch.setattr("deploy.experiments.bench_zenoh.bench_zenoh", fake)
    assert bench.main(["zenoh"]) == 0
    assert seen["runs"] == [(100, 1), (300, 1), (1000, None), (3000, None), (10000, None)]
    assert seen["how"].floor == DEFAULT_FLOOR and DEFAULT_FLOOR.parts[-3:] == ("shared", "bench", "floor.py")
    assert bench.main(["zenoh", "--per-robot", "", "--sizes", "100000", "--no-floor"]) == 0
    assert seen["runs"] == [(100000, None)] and seen["how"].floor is None
    with pytest.raises(SystemExit) as bad:
        bench.main(["zenoh", "--sizes", "1000:0"])
    assert bad.value.code == 2 and "bad run '1000:0'" in capsys.readouterr().err


def test_a_floor_that_cannot_run_is_a_note(tmp_path):
    assert floor_unavailable(None) == "not run (--no-floor)"
    assert "no " in (floor_unavailable(tmp_path / "floor.py") or "")


def test_cpu_and_memory_come_from_proc():
    assert cpu_seconds(os.getpid()) > 0
    assert proc_kb(os.getpid(), "status", "VmHWM") > 1000  # [kB] an interpreter with numpy loaded
    assert proc_kb(os.getpid(), "smaps_rollup", "Pss") > 1000
    gone = 2**22 + 1  # above the kernel's pid_max default
    assert cpu_seconds(gone) == 0.0 and proc_kb(gone, "status", "VmHWM") == 0


FAKE_FLOOR = """
import json, pathlib, sys
pathlib.Path(__file__).with_name("argv.json").write_text(json.dumps(sys.argv[1:]))
print("noise")
print(json.dumps({"robots": 30, "procs": 2, "rounds_final": 5, "final_s": 0.25, "match": True}))
"""


@pytest.mark.slow
@pytest.mark.zenoh
def test_one_packed_row_end_to_end(tmp_path, capsys):
    floor = tmp_path / "floor.py"
    floor.write_text(FAKE_FLOOR)
    how = ZenohBench(tmp_path / "out", floor, max_wait=60.0, ready_timeout=60.0)
    assert bench_zenoh([(30, 15)], how) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == HEADER
    cols = lines[1].split()
    assert cols[:2] == ["30", "2"] and cols[-1] == "match", lines
    rounds, depth, final, conv, floor_s, ratio = cols[2:8]
    assert 0 <= float(final) <= float(conv)
    # rounds is the last round anything changed, counted from round 0: rounds a process idled alone
    # before the other one was up count too, so only the lower bound is a property of the run. And a
    # process may step on the other's batch of the same round (it ran a round ahead: the synchronizer
    # hands on the oldest later one), so the last change may come a round before the hop depth
    assert 0 < int(depth) <= int(rounds) + 1
    assert floor_s == "0.250" and float(ratio) == pytest.approx(float(conv) / 0.25, abs=0.1)
    startup, cpu, peak = (float(c) for c in cols[8:11])
    agents_pss, all_pss = (float(c) for c in cols[11].split("/"))
    # CPU time counts in clock ticks: a 30-robot swarm may converge within one of them
    assert startup > 0 and cpu >= 0 and peak >= all_pss >= agents_pss > 0
    scenario = json.loads((tmp_path / "out" / "generated-30.json").read_text())
    assert len(scenario["robots"]) == 30  # an explicit list, as the floor needs
    scenario_arg, procs_flag, procs = json.loads((tmp_path / "argv.json").read_text())
    assert scenario_arg.endswith("generated-30.json") and procs_flag == "--procs" and 1 <= int(procs) <= 2


def test_a_size_the_machine_cannot_hold_is_a_failed_row_not_a_traceback(tmp_path, monkeypatch, capsys):
    from deploy.launch import layout, swarm

    tiny = layout.Machine(cores=2, mem_available_kb=10_000)
    monkeypatch.setattr(swarm, "this_machine", lambda: tiny)
    monkeypatch.setattr(layout, "this_machine", lambda: tiny)
    assert bench_zenoh([(30, None)], ZenohBench(tmp_path / "out", None)) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "floor: not run (--no-floor)" and out[1] == HEADER
    row = out[2]
    assert row.split()[:2] == ["30", "failed:"] and "run at most 0 robots here, or --force" in row, row


def test_whole_flags_and_its_row(monkeypatch, capsys):
    from deploy.experiments.bench_whole import Row

    seen = {}
    monkeypatch.setattr("deploy.experiments.bench_whole.bench_whole", lambda *a: seen.update(args=a) or 0)
    assert bench.main(["whole"]) == 0
    sizes, lone, floor_dir, _out, repeat, _timeout = seen["args"]
    assert (sizes, lone, repeat) == (
        [1000, 3000, 10000, 100000],
        [300],
        1,
    ) and floor_dir == DEFAULT_FLOOR.parent
    for bad in (["--sizes", "1k"], ["--sizes", "1"], ["--repeat", "0"]):
        with pytest.raises(SystemExit) as err:
            bench.main(["whole", *bad])
        assert err.value.code == 2
    capsys.readouterr()
    row = Row(3000, False, 0.06, 2.0, 0.3, 2.1, 7.7, "53 / 53", "match")
    assert (
        row.cells()
        == "| 3,000 | packed (auto) | 0.060 | 0.30 | 5.0x | 2.0 | 2.1 | 7.7 | 3.9x | 53 / 53 | match |"
    )
    failed = Row(300, True, None, None, None, None, 60.0, "-", "exit 1").cells()
    assert failed == "| 300 | one process per robot | - | - | - | - | - | 60.0 | - | - | exit 1 |"
