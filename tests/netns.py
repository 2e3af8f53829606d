"""Network-namespace hosts for tests: N namespaces on one private subnet, joined through a bridge.

    with NetnsLab(3) as lab:            # hosts lab.hosts[0..2], addresses lab.address(0..2)
        p = lab.run_in(0, [sys.executable, "prog.py"])
        lab.link_down(2)                # pull host 2's cable: nothing errors, packets just vanish
        lab.link_up(2)

Layout, none of it in the root namespace (the machine's own network is never touched):

    <tag>br   the switch: bridge br0 and one port h<k> per host (one end of a veth pair)
    <tag>h<k> host k: eth0 (the other end) with 10.213.<s>.<k+1>/24, and lo up

<tag> is "sp<pid>x<random>", so parallel runs never collide; every lab has its own bridge, so the subnets
may even repeat between labs. link_down/up act on the switch port h<k>, like a cut cable: the host's own
eth0 stays up and its sockets see no error, so only Zenoh's lease can notice.

Cleanup (close(), also on an exception in the with-block, and from a fixture's finally) ends every
process started with run_in (SIGTERM to its process group, SIGKILL after a grace period), then any
process still inside the lab's namespaces, then deletes the namespaces, which destroys their veths and
the bridge. sweep_stale() removes the namespaces of an earlier run whose pytest process is gone.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import subprocess
from collections.abc import Sequence
from typing import Self

SUBNET_PREFIX = "10.213"  # 10.213.<s>.0/24: used only inside the labs' own namespaces
_NAME_RE = re.compile(r"^sp(\d+)x[0-9a-f]+(br|h\d+)$")
_GRACE_S = 3.0


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no iproute2, no permission); tests skip with this text."""


def unavailable_reason() -> str | None:
    """Why a NetnsLab cannot be built on this machine, or None when it can."""
    if os.geteuid() != 0:
        return "network namespace tests need root (ip netns add)"
    if shutil.which("ip") is None:
        return "network namespace tests need iproute2 (the `ip` command)"
    probe = f"sp{os.getpid()}x{secrets.token_hex(3)}h0"
    r = subprocess.run(["ip", "netns", "add", probe], check=False, capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip() or r.returncode}"
    try:  # what start() needs: a bridge and a veth pair, inside the probe namespace only
        for args in (
            ["link", "add", "br0", "type", "bridge"],
            ["link", "add", "h0", "type", "veth", "peer", "name", "eth0"],
        ):
            r = subprocess.run(["ip", "-n", probe, *args], check=False, capture_output=True, text=True)
            if r.returncode != 0:
                return f"`ip link add ... type {args[4]}` failed: {r.stderr.strip() or r.returncode}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], check=False, capture_output=True)
    return None


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], check=False, capture_output=True, text=True)
    if r.returncode != 0:
        raise NetnsUnavailable(f"ip {' '.join(args)}: {r.stderr.strip()}")


def _netns_list() -> list[str]:
    r = subprocess.run(["ip", "netns", "list"], check=False, capture_output=True, text=True)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def _pids_in(ns: str) -> list[int]:
    r = subprocess.run(["ip", "netns", "pids", ns], check=False, capture_output=True, text=True)
    return [int(p) for p in r.stdout.split() if p.isdigit()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale() -> list[str]:
    """Delete lab namespaces left by a run whose pytest process no longer exists; returns their names."""
    removed = []
    for ns in _netns_list():
        m = _NAME_RE.match(ns)
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            for pid in _pids_in(ns):  # only processes inside a namespace this project made
                _kill_pid(pid)
            subprocess.run(["ip", "netns", "del", ns], check=False, capture_output=True)
            removed.append(ns)
    return removed


def _kill_pid(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


class NetnsLab:
    """N namespace hosts on one bridge; see the module docstring."""

    def __init__(self, n: int, *, tag: str | None = None) -> None:
        if not 1 <= n <= 250:
            raise ValueError(f"expected 1..250 hosts, got {n}")
        self.n = n
        self.tag = tag or f"sp{os.getpid()}x{secrets.token_hex(3)}"
        self.bridge_ns = f"{self.tag}br"
        self.hosts = [f"{self.tag}h{k}" for k in range(n)]
        self.subnet = f"{SUBNET_PREFIX}.{secrets.randbelow(256)}"
        self._made: list[str] = []
        self._procs: list[subprocess.Popen] = []

    # -- addresses ----------------------------------------------------------------------------------------

    def address(self, k: int) -> str:
        return f"{self.subnet}.{k + 1}"

    def _ns(self, host: int | str) -> str:
        return self.hosts[host] if isinstance(host, int) else host

    def _port(self, host: int | str) -> str:
        return f"h{self.hosts.index(self._ns(host))}"

    # -- life cycle ---------------------------------------------------------------------------------------

    def __enter__(self) -> Self:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        br = self.bridge_ns
        self._add_ns(br)
        _ip("-n", br, "link", "add", "br0", "type", "bridge")
        _ip("-n", br, "link", "set", "br0", "up")
        for k, ns in enumerate(self.hosts):
            self._add_ns(ns)
            _ip("-n", br, "link", "add", f"h{k}", "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", br, "link", "set", f"h{k}", "master", "br0")
            _ip("-n", br, "link", "set", f"h{k}", "up")
            _ip("-n", ns, "addr", "add", f"{self.address(k)}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def _add_ns(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._made.append(ns)

    def close(self) -> None:
        """End what run_in started and delete every namespace this lab made. Safe to call twice."""
        for p in self._procs:
            _terminate_group(p)
        self._procs.clear()
        for ns in reversed(self._made):
            for pid in _pids_in(ns):  # anything a child left behind inside our namespace
                _kill_pid(pid)
            subprocess.run(["ip", "netns", "del", ns], check=False, capture_output=True)
        self._made.clear()

    def leftovers(self) -> list[str]:
        """Namespaces of this lab that still exist (empty after close())."""
        mine = set(self.hosts) | {self.bridge_ns}
        return [ns for ns in _netns_list() if ns in mine]

    # -- processes ----------------------------------------------------------------------------------------

    def run_in(self, host: int | str, argv: Sequence[str], **popen: object) -> subprocess.Popen:
        """Start argv inside a host's namespace, in a process group of its own; the lab ends it on close()."""
        defaults: dict[str, object] = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
        defaults.update(popen)
        p = subprocess.Popen(
            ["ip", "netns", "exec", self._ns(host), *argv], start_new_session=True, **defaults
        )  # type: ignore[call-overload]
        self._procs.append(p)
        return p

    def stop(self, p: subprocess.Popen) -> int:
        """End one process started by run_in (its whole group) and return its exit status."""
        _terminate_group(p)
        if p in self._procs:
            self._procs.remove(p)
        return p.returncode

    # -- partitions ---------------------------------------------------------------------------------------

    def link_down(self, host: int | str) -> None:
        _ip("-n", self.bridge_ns, "link", "set", self._port(host), "down")

    def link_up(self, host: int | str) -> None:
        _ip("-n", self.bridge_ns, "link", "set", self._port(host), "up")


def _terminate_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout=_GRACE_S)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
    for stream in (p.stdout, p.stderr, p.stdin):
        if stream is not None:
            stream.close()
