"""A fork server for agent processes: one interpreter imports the agent code once, then forks a process
per request, each running `agent.run.process` as if started by `python -m agent.run.process ARGS`.

    python -m agent.run.forkserver --control-fd FD --stdin-eof-exit

Starting hundreds of one-robot processes as fresh interpreters spends most of a small machine's CPU on
interpreters and imports, each its own; forked, the children share the server's imported code and
data copy-on-write. The launcher's side is deploy/launch/forks.py; the launcher still owns each child.

Zenoh: the server never touches a Zenoh session, config or runtime. zenoh-python's module init only
registers its submodules; the Rust runtime's threads start with the first session (`zenoh.open`, even
one that fails to connect). A process with threads cannot be forked safely (the child has only the
forking thread, and whatever lock another thread held stays held), so the server checks before each
fork that it is still a single thread, and refuses to fork otherwise. Each child opens its own session
after the fork, as a fresh interpreter does.

Requests come over the Unix SOCK_SEQPACKET socket FD (inherited from the launcher), one a message: JSON
{"args": [...]} with three descriptors attached (the child's stdin, stdout and stderr). The server
answers `pid N` (or `error WHY`) for each, in order, and `exit N STATUS` (STATUS as asyncio's
returncode: negative for a signal) when it reaps a child.

Every child is in a session and process group of its own (the launcher signals it by its pid, as it
does the processes it starts itself), reads its stdin from the launcher (--stdin-eof-exit: it ends
when the launcher dies, even by SIGKILL), and gets SIGKILL if the server dies (PR_SET_PDEATHSIG). The
server ends on SIGTERM, SIGINT or its stdin's end: it sends SIGTERM to the children still running,
SIGKILL after a grace period, reaps them all, and exits.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import json
import os
import selectors
import signal
import socket
import sys
import time
import traceback

import agent.run.process
from agent.core.models import plan_model
from agent.lifecycle import add_stdin_eof_exit_arg

PR_SET_PDEATHSIG = 1
TERM_GRACE = 4.0  # [s] between SIGTERM and SIGKILL of the children still running at the end
MAX_REQUEST = 1 << 20  # [B] one request's JSON line
PRELOAD = (
    "uvloop",
    "agent.signing.envelope",
    "agent.signing.material",
    "agent.signing.signers",
    "agent.signing.verifier",
)


def preload() -> None:
    """Import what a child may need besides agent.run.process, where it is installed: signed mode's
    cryptography, uvloop. numpy stays out (its thread pools start at import)."""
    plan_model("paper")  # the default model's modules (others may bring numpy)
    for name in PRELOAD:
        with contextlib.suppress(ImportError):
            __import__(name)
    # What a child's first steps import on their way, once here: argparse's help formatter (shutil) as
    # the agent's parser is built, and the like; a child paid for them itself (4-8 ms of CPU each).
    import agent.run.process

    agent.run.process.build_parser().parse_args(["--ids", "0"])


def threads() -> int:
    """This process's threads (Linux)."""
    return len(os.listdir("/proc/self/task"))


def status_of(wait_status: int) -> int:
    """A waitpid status as asyncio's returncode: the exit code, or minus the signal that ended it."""
    return os.waitstatus_to_exitcode(wait_status)


def die_with_parent(parent: int) -> None:
    """SIGKILL when the server dies; if it is already gone, exit at once."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        os._exit(125)
    if os.getppid() != parent:  # died between the fork and the prctl
        os._exit(125)


def run_child(args: list[str], fds: list[int], parent: int, inherited: list[int]) -> None:
    """In the forked child: become a process of its own, then run the agent process. Never returns."""
    code = 1
    try:
        # The server's handlers off first: until setsid, no signal can be sent to this process's own
        # group, and a signal to the server's handler here would wake the server as if it were its own
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_DFL)
        os.setsid()
        die_with_parent(parent)
        for k, fd in enumerate(fds):
            os.dup2(fd, k)
        for fd in {*fds, *inherited} - {0, 1, 2}:
            with contextlib.suppress(OSError):
                os.close(fd)
        code = agent.run.process.main(args)
    except SystemExit as exc:  # argparse's errors and --help
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:
        code = 130
    except Exception:  # noqa: BLE001  (what an interpreter would print before it exits 1)
        traceback.print_exc()
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os._exit(code)


class Server:
    def __init__(self, control: socket.socket, stdin_eof_exit: bool) -> None:
        self.control = control
        self.children: set[int] = set()
        self.stopping = False
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_w, False)
        os.set_blocking(self.wake_r, False)
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.wake_r, selectors.EVENT_READ, "signal")
        self.sel.register(control, selectors.EVENT_READ, "control")
        if stdin_eof_exit:
            self.sel.register(0, selectors.EVENT_READ, "stdin")

    def serve(self) -> int:
        signal.set_wakeup_fd(self.wake_w)
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: None)  # the wake-up byte says which
        print("ready fork server", flush=True)
        while not self.stopping:
            for key, _ in self.sel.select():
                if key.data == "signal":
                    self.on_signals()
                elif key.data == "control":
                    self.on_control()
                elif not os.read(0, 4096):  # stdin's end: the launcher is gone
                    self.stopping = True
        self.end_children()
        return 0

    def on_signals(self) -> None:
        with contextlib.suppress(BlockingIOError):
            for sig in os.read(self.wake_r, 512):
                if sig in (signal.SIGTERM, signal.SIGINT):
                    self.stopping = True
        self.reap()

    def reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            self.children.discard(pid)
            self.tell(f"exit {pid} {status_of(status)}")

    def tell(self, line: str) -> None:
        with contextlib.suppress(OSError):
            self.control.send(line.encode())

    def on_control(self) -> None:
        try:
            data, fds, _flags, _addr = socket.recv_fds(self.control, MAX_REQUEST, 3)
        except OSError:
            data, fds = b"", []
        try:
            if not data:  # the launcher closed its end
                self.stopping = True
            elif len(fds) != 3:
                self.tell("error a request carries three descriptors: stdin, stdout, stderr")
            else:
                self.fork(_args(data), fds)
        except ValueError as exc:
            self.tell(f"error {exc}")
        finally:
            for fd in fds:
                os.close(fd)

    def fork(self, args: list[str], fds: list[int]) -> None:
        if self.stopping:
            self.tell("error the fork server is stopping")
            return
        if threads() != 1:  # see the module's doc: never fork a process with threads
            self.tell(f"error the fork server has {threads()} threads: it does not fork")
            return
        sys.stdout.flush()
        sys.stderr.flush()
        inherited = [self.wake_r, self.wake_w, self.control.fileno(), self.sel.fileno()]
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:
            run_child(args, fds, parent, inherited)
        self.children.add(pid)
        self.tell(f"pid {pid}")

    def end_children(self) -> None:
        for pid in self.children:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGTERM)
        deadline = time.monotonic() + TERM_GRACE
        while self.children and time.monotonic() < deadline:
            self.reap()
            if self.children:
                self.sel.select(timeout=0.05)
                with contextlib.suppress(BlockingIOError):
                    os.read(self.wake_r, 512)
        for pid in self.children:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)
        while self.children:
            pid, status = os.waitpid(-1, 0)
            self.children.discard(pid)
            self.tell(f"exit {pid} {status_of(status)}")


def _args(data: bytes) -> list[str]:
    try:
        args = json.loads(data)["args"]
    except (ValueError, KeyError, TypeError):
        raise ValueError('a request is JSON {"args": [...]}') from None
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise ValueError("args must be a list of strings")
    return args


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agent.run.forkserver", description=__doc__.split("\n\n")[0])
    p.add_argument("--control-fd", type=int, required=True, help="the Unix socket the requests come on")
    add_stdin_eof_exit_arg(p)
    args = p.parse_args(argv)
    if not sys.platform.startswith("linux"):
        print("forkserver: needs Linux (PR_SET_PDEATHSIG, /proc)", file=sys.stderr)
        return 2
    preload()
    control = socket.socket(fileno=args.control_fd)
    # What the imports built lives as long as every child: out of the collector's sight, so that its
    # passes do not write to (and so copy) the pages the children share.
    gc.collect()
    gc.freeze()
    return Server(control, args.stdin_eof_exit).serve()


if __name__ == "__main__":
    sys.exit(main())
