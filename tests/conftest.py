"""Fixtures shared by the test modules, and the guard that keeps the fast part of the suite fast.

Markers (pyproject.toml): `zenoh` for a test that opens a Zenoh session or starts a process, `netns`
for one that builds test hosts in network namespaces, `slow` for one that takes more than a few
seconds. `pytest -m "not zenoh and not netns and not slow"` runs the rest in seconds; the guard below
makes a test that opens a session or starts a process without its marker fail, so the fast part
cannot quietly grow slow.
"""

from __future__ import annotations

import subprocess

import pytest
import zenoh
from processes import Procs


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    yield ps
    ps.close()


_GUARD = pytest.StashKey[pytest.MonkeyPatch]()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Before the test's fixtures: a module-scoped fixture that starts a swarm counts too."""
    if item.get_closest_marker("zenoh") or item.get_closest_marker("netns"):
        return

    def refuse(*_args: object, **_kwargs: object) -> None:
        raise AssertionError(
            f"{item.nodeid} opens a Zenoh session or starts a process: mark it zenoh (or netns)"
        )

    guard = item.stash[_GUARD] = pytest.MonkeyPatch()
    guard.setattr(zenoh, "open", refuse)
    guard.setattr(subprocess, "Popen", refuse)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_teardown(item: pytest.Item) -> None:
    guard = item.stash.get(_GUARD, None)
    if guard is not None:
        guard.undo()
