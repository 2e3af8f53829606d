"""The launcher's side of the agents' fork server (agent/run/forkserver.py): one-robot agent processes
forked from one interpreter that imported the agent code once, instead of a fresh interpreter each.

The server is a child of the Supervisor like any other (its own process group, a stdin pipe, ended on
the way out). Each process it forks is a Child of the same Supervisor too: the launcher makes the
child's stdin and stdout pipes and opens its log, hands them to the server with the request, and gets
its pid back, so that readiness, logs, the pids file, SIGTERM/SIGKILL of its process group and the
ready and exit waits are those of a process it started itself. Only the exit status comes from the
server (its parent, which reaps it); if the server dies first, its children die with it
(PR_SET_PDEATHSIG), and a pidfd then says when each is gone.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import sys
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING, BinaryIO

if TYPE_CHECKING:
    from deploy.launch.supervisor import Child, Supervisor

AGENT_MODULE = "agent.run.process"  # what the server runs; any other argv is exec'd as before
# Requests on their way at once: one at a time, each waiting for its reply, 300 forks took seconds (the
# newborn children took the CPU from the server between two); the bound keeps the descriptors in
# flight (three a request) well below the limits
IN_FLIGHT = 16
REPLY = 65536  # [B] at most one control message


def available() -> bool:
    """The server needs Linux (PR_SET_PDEATHSIG, pidfds, /proc)."""
    return sys.platform.startswith("linux") and hasattr(os, "pidfd_open")


def forkable(argv: Sequence[str]) -> bool:
    """An argv the server can run: `python -m agent.run.process ...` of this interpreter."""
    return len(argv) >= 3 and argv[0] == sys.executable and list(argv[1:3]) == ["-m", AGENT_MODULE]


async def start_agents(
    sup: Supervisor, argvs: Sequence[tuple[str, list[str]]], forks: ForkServer | None, timeout: float
) -> list[Child]:
    """Agent processes (name, argv) as children of sup: forked by `forks` once it is ready, several
    requests on their way at once (IN_FLIGHT), or each its own interpreter when there is no server."""
    if forks is None:
        return [await sup.spawn(name, argv) for name, argv in argvs]
    await sup.wait_ready(forks.child, timeout)
    async with asyncio.TaskGroup() as forking:
        spawns = [forking.create_task(sup.spawn(name, argv, via=forks)) for name, argv in argvs]
    return [t.result() for t in spawns]


class _PipeEnd:
    """The write end of a child's stdin: close() is all a launcher does with it (its end: EOF)."""

    def __init__(self, fd: int) -> None:
        self.fd: int | None = fd

    def close(self) -> None:
        if self.fd is not None:
            fd, self.fd = self.fd, None
            os.close(fd)


class ForkedProcess:
    """A forked child as the Supervisor sees it: what it uses of asyncio.subprocess.Process."""

    def __init__(self, pid: int, stdin: _PipeEnd, stdout: asyncio.StreamReader) -> None:
        self.pid = pid
        self.stdin = stdin
        self.stdout = stdout
        self.returncode: int | None = None
        self._done = asyncio.Event()

    async def wait(self) -> int:
        await self._done.wait()
        assert self.returncode is not None
        return self.returncode

    def exited(self, status: int) -> None:
        if self.returncode is None:
            self.returncode = status
            self._done.set()

    def orphaned(self, loop: asyncio.AbstractEventLoop) -> None:
        """The server is gone without saying how this child ended: it dies of PDEATHSIG; once a pidfd
        says it is gone (or it is gone already), it counts as killed. (Opened only now: a pidfd a child
        from the start would be 300 more descriptors for a run that hardly ever needs them.)"""
        if self.returncode is not None:
            return
        try:
            fd = os.pidfd_open(self.pid)
        except ProcessLookupError:
            self.exited(-signal.SIGKILL)
            return

        def gone() -> None:
            loop.remove_reader(fd)
            os.close(fd)
            self.exited(-signal.SIGKILL)

        loop.add_reader(fd, gone)


class ForkServer:
    """`fs = await ForkServer.spawn(sup, name)`; then `sup.spawn(..., via=fs)`."""

    def __init__(self, sock: socket.socket, child: Child) -> None:
        self.sock = sock
        self.child = child
        self.procs: dict[int, ForkedProcess] = {}
        self._replies: deque[asyncio.Future[str]] = deque()
        self._slots = asyncio.Semaphore(IN_FLIGHT)
        self._loop = asyncio.get_running_loop()
        self._closed = False
        self._loop.add_reader(sock.fileno(), self._on_message)

    @classmethod
    async def spawn(cls, sup: Supervisor, name: str) -> ForkServer:
        """Start the server as a child of sup; it forks nothing before its ready line
        (`await sup.wait_ready(server.child, timeout)`), so requests wait for it."""
        from deploy.launch.supervisor import python_argv

        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            argv = python_argv(
                "agent.run.forkserver", "--control-fd", str(theirs.fileno()), "--stdin-eof-exit"
            )
            child = await sup.spawn(name, argv, pass_fds=(theirs.fileno(),))
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        server = cls(ours, child)
        sup.fork_servers.append(server)
        return server

    async def fork(self, argv: Sequence[str], stderr: BinaryIO) -> ForkedProcess:
        """A child running argv (forkable), its stderr into `stderr`. RuntimeError if the server
        refuses or is gone."""
        if not forkable(argv):
            raise ValueError(f"the fork server runs {AGENT_MODULE} only, not {' '.join(argv[:3])}")
        in_r, in_w = os.pipe()
        out_r, out_w = os.pipe()
        try:
            async with self._slots:
                if self._closed:
                    raise RuntimeError(f"the fork server exited (log: {self.child.log})")
                reply: asyncio.Future[str] = self._loop.create_future()
                request = json.dumps({"args": list(argv[3:])}).encode()
                # sent and queued with no await between: the replies come in the requests' order
                socket.send_fds(self.sock, [request], [in_r, out_w, stderr.fileno()])
                self._replies.append(reply)
                answer = await reply
        except BaseException:  # a child forked for a request given up on sees its stdin's end
            for fd in (in_w, out_r):
                os.close(fd)
            raise
        finally:
            for fd in (in_r, out_w):
                os.close(fd)
        kind, _, rest = answer.partition(" ")
        if kind != "pid":
            for fd in (in_w, out_r):
                os.close(fd)
            raise RuntimeError(f"the fork server refused: {rest} (log: {self.child.log})")
        reader = asyncio.StreamReader()
        await self._loop.connect_read_pipe(
            lambda: asyncio.StreamReaderProtocol(reader), os.fdopen(out_r, "rb", buffering=0)
        )
        proc = ForkedProcess(int(rest), _PipeEnd(in_w), reader)
        self.procs[proc.pid] = proc
        return proc

    def _on_message(self) -> None:
        try:
            data = self.sock.recv(REPLY)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._gone()
            return
        line = data.decode(errors="replace")
        if line.startswith("exit "):
            _, pid, status = line.split()
            proc = self.procs.pop(int(pid), None)
            if proc is not None:
                proc.exited(int(status))
        elif self._replies:
            reply = self._replies.popleft()
            if not reply.done():  # not given up on
                reply.set_result(line)

    def _gone(self) -> None:
        """The server closed its end (it exited): no more replies; its children die with it."""
        if self._closed:
            return
        self._closed = True
        self._loop.remove_reader(self.sock.fileno())
        while self._replies:
            reply = self._replies.popleft()
            if not reply.done():
                reply.set_result("error the fork server exited")
        for proc in self.procs.values():
            proc.orphaned(self._loop)
        self.procs.clear()

    def close(self) -> None:
        """After the server was stopped: what it did not report, its pidfds tell."""
        self._gone()
        self.sock.close()
