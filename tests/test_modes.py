"""What a run leaves in its folder gets its modes whatever the umask (sim_world/modes.py): the folders
of its state, logs, events and secrets 0700 and their files 0600; result.json and the pictures 0644.
Issue 26's attack: a run under umask 000 left logs/, state/, run.json and result.json world-writable."""

from __future__ import annotations

import contextlib
import os
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from deploy.launch.supervisor import Supervisor
from sim_world.modes import PRIVATE_DIR, PRIVATE_FILE, SHARED_FILE
from sim_world.result import write_atomically, write_result
from sim_world.service import Journal

SWARMPATH = [sys.executable, "-m", "deploy.cli"]


@contextlib.contextmanager
def umask(mask: int) -> Iterator[None]:
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_the_writers_set_their_modes_under_any_umask(tmp_path: Path) -> None:
    for mask in (0o000, 0o077):
        out = tmp_path / f"u{mask:o}"
        with umask(mask):
            assert mode(write_atomically(out / "timeline.msgpack", lambda f: f.write(b"x"))) == PRIVATE_FILE
            assert mode(write_result(out, {"v": 1})) == SHARED_FILE
            journal = Journal(out / "state" / "journal.jsonl", "fig5_simple")
            journal.close()
        assert mode(out / "state") == PRIVATE_DIR and mode(out / "state" / "journal.jsonl") == PRIVATE_FILE


@pytest.mark.zenoh  # starts a process
async def test_the_supervisors_logs_are_its_users_alone(tmp_path: Path) -> None:
    with umask(0):
        async with Supervisor(tmp_path / "logs") as sup:
            child = await sup.spawn("echo", [sys.executable, "-c", "import sys; sys.stderr.write('hi')"])
            await child.proc.wait()
    assert mode(tmp_path / "logs") == PRIVATE_DIR
    assert {p.name: mode(p) for p in (tmp_path / "logs").iterdir()} == {
        "pids": PRIVATE_FILE,
        "echo.log": PRIVATE_FILE,
    }


@pytest.mark.zenoh
def test_a_run_under_umask_000_leaves_nothing_writable_by_others(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        ["sh", "-c", 'umask 000 && exec "$@"', "sh", *SWARMPATH, "run", "fig5_simple", "--out", str(out),
         "--swarm", "modes1", "--timeout", "30"],
        check=False, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    shared = {"result.json", "network.png", "transport.gif"}
    for path in [out, *out.rglob("*")]:
        if path == out:
            continue
        got = mode(path)
        assert not got & 0o022, f"{path} is {got:o}: writable by others"
        if path.is_dir():
            assert got == PRIVATE_DIR, f"{path} is {got:o}"
        elif path.name in shared and path.parent == out:
            assert got == SHARED_FILE, f"{path} is {got:o}"
        elif path.parent.name == "creds" and path.suffix in (".crt", ".json"):  # public, in a 0700 folder
            assert got in (PRIVATE_FILE, SHARED_FILE), f"{path} is {got:o}"
        else:
            assert got == PRIVATE_FILE, f"{path} is {got:o}"
    assert {"logs", "state", "creds", "run.json"} <= {p.name for p in out.iterdir()}
