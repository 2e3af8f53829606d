"""The agents' fork server (agent/run/forkserver.py, deploy/launch/forks.py): forked children are the
Supervisor's like exec'd ones (ready line, exit status, stdin's end), and none outlives the server."""

from __future__ import annotations

import asyncio
import os
import signal
import sys

import pytest
from processes import alive, until

from deploy.launch.forks import ForkServer, forkable
from deploy.launch.supervisor import Supervisor, python_argv

pytestmark = [pytest.mark.zenoh, pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux")]

# an agent process that stays up: a peer session needs nobody to connect to, and it waits for a world
WAITING = ["--ids", "3", "--cfg-set", 'mode:"peer"', "--listen", "tcp/127.0.0.1:0", "--ready-timeout", "60"]


def agent_argv(*args: str) -> list[str]:
    return python_argv("agent.run.process", *args)


def test_what_the_server_imports_starts_no_thread():
    """numpy, scipy or shapely imported by anything an agent process imports starts thread pools, and
    the server then refuses every fork (once, a numpy import in agent/run/loss.py failed 15 tests)."""
    import subprocess

    probe = (
        "import sys, agent.run.forkserver as f; f.preload(); "
        "print(sorted(m for m in ('numpy', 'scipy', 'shapely') if m in sys.modules), f.threads())"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.split() == ["[]", "1"], out.stdout + out.stderr


def test_only_the_agent_process_is_forked():
    assert forkable(agent_argv("--ids", "1"))
    assert not forkable(python_argv("deploy.cli", "world", "x"))
    assert not forkable(["python3", "-m", "agent.run.process"])


def test_a_forked_child_is_the_supervisors_own(tmp_path):
    async def main() -> None:
        async with Supervisor(tmp_path / "logs") as sup:
            forks = await ForkServer.spawn(sup, "forks")
            await sup.wait_ready(forks.child, 30)
            helped = await sup.spawn("help", agent_argv("--help"), via=forks)
            assert helped.pid != forks.child.pid and os.getpgid(helped.pid) in (helped.pid, forks.child.pid)
            assert b"--ids" in await helped.proc.stdout.read()
            assert await helped.proc.wait() == 0
            bad = await sup.spawn("bad", agent_argv("--ids", "1", "--no-such-flag"), via=forks)
            assert (
                await bad.proc.wait() == 2 and "unrecognized arguments: --no-such-flag" in bad.last_log_line()
            )
            # a waiting agent ends on its stdin's end, as an exec'd one does
            waiting = await sup.spawn("waiting", agent_argv(*WAITING, "--stdin-eof-exit"), via=forks)
            await until(lambda: os.getpgid(waiting.pid) == waiting.pid, 10)  # its own process group
            waiting.proc.stdin.close()
            async with asyncio.timeout(20):
                assert await waiting.proc.wait() == 0
            # and one left running is ended on the way out, by its group like any child
            left = await sup.spawn("left", agent_argv(*WAITING), via=forks)
        assert left.proc.returncode is not None and not alive(left.pid)
        assert f"left {left.pid}" in (tmp_path / "logs" / "pids").read_text()

    asyncio.run(main())


def test_no_forked_child_outlives_its_server(tmp_path):
    async def main() -> None:
        async with Supervisor(tmp_path / "logs") as sup:
            forks = await ForkServer.spawn(sup, "forks")
            await sup.wait_ready(forks.child, 30)
            kids = [await sup.spawn(f"a{k}", agent_argv(*WAITING), via=forks) for k in range(3)]
            await until(lambda: all(os.getpgid(k.pid) == k.pid for k in kids), 10)
            os.kill(forks.child.pid, signal.SIGKILL)  # its children get SIGKILL from the kernel
            async with asyncio.timeout(20):
                codes = await asyncio.gather(*(k.proc.wait() for k in kids))
            assert codes == [-signal.SIGKILL] * 3 and not any(alive(k.pid) for k in kids)
            with pytest.raises(RuntimeError, match="fork server exited"):
                await sup.spawn("late", agent_argv(*WAITING), via=forks)

    asyncio.run(main())
