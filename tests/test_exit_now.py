"""agent/lifecycle.py exit_now: a service's process ends with its status, its atexit handlers run and
what it printed reaches its pipes, without the interpreter's teardown."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROGRAM = """
import atexit, sys
from agent.lifecycle import exit_now

class Noisy:
    def __del__(self):  # the teardown that exit_now skips would run it
        print("freed", flush=True)

kept = Noisy()
atexit.register(lambda: print("atexit ran"))
print("said", end="")  # not flushed: a pipe's buffer
print("warned", file=sys.stderr, end="")
exit_now(3)
"""


@pytest.mark.zenoh  # starts a process
def test_exit_now_runs_atexit_flushes_and_skips_the_teardown():
    done = subprocess.run(
        [sys.executable, "-c", PROGRAM], check=False, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 3
    assert done.stdout == "saidatexit ran\n"
    assert done.stderr == "warned"
