"""The namespace-hosts helper itself: hosts reach each other, a cut link cuts, and nothing is left behind."""

from __future__ import annotations

import subprocess
import sys
import time

import netns
import pytest
from netns import NetnsLab, unavailable_reason

_reason = unavailable_reason()
needs_netns = pytest.mark.skipif(_reason is not None, reason=_reason or "")

SERVER = """
import socket, sys
s = socket.create_server((sys.argv[1], 9000))
print("ready", flush=True)
while True:
    c, _ = s.accept()
    c.sendall(b"hi")
    c.close()
"""
CLIENT = """
import socket, sys
try:
    with socket.create_connection((sys.argv[1], 9000), timeout=1.0) as c:
        print(c.recv(2).decode())
except OSError as e:
    print("failed", e)
"""


def _root_network() -> tuple[str, str]:
    links = subprocess.run(["ip", "-o", "link"], check=False, capture_output=True, text=True).stdout
    addrs = subprocess.run(["ip", "-o", "addr"], check=False, capture_output=True, text=True).stdout
    return "\n".join(sorted(line.split("link/")[0] for line in links.splitlines())), addrs


def test_skip_reasons(monkeypatch):
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    assert unavailable_reason() == "network namespace tests need root (ip netns add)"
    monkeypatch.setattr(netns.os, "geteuid", lambda: 0)
    monkeypatch.setattr(netns.shutil, "which", lambda _: None)
    assert unavailable_reason() == "network namespace tests need iproute2 (the `ip` command)"


@pytest.mark.netns
@pytest.mark.zenoh
@needs_netns
def test_hosts_talk_and_a_cut_link_stops_them():
    before = _root_network()
    with NetnsLab(2) as lab:
        assert _root_network() == before  # nothing of the lab lives in the root namespace
        server = lab.run_in(0, [sys.executable, "-c", SERVER, lab.address(0)])
        assert server.stdout is not None and server.stdout.readline().strip() == "ready"

        def call() -> str:
            p = lab.run_in(1, [sys.executable, "-c", CLIENT, lab.address(0)])
            out, _ = p.communicate(timeout=10)
            return out.strip()

        assert call() == "hi"
        lab.link_down(1)
        assert call().startswith("failed")
        lab.link_up(1)
        # a SYN sent while the bridge port comes back can be lost, and its retry is past the client's
        # 1 s: the link is back once a call gets through, within a deadline
        deadline = time.monotonic() + 15.0
        while (got := call()) != "hi" and time.monotonic() < deadline:
            pass
        assert got == "hi"
    assert lab.leftovers() == []
    assert server.poll() is not None  # ended with the lab
    assert _root_network() == before


@pytest.mark.netns
@pytest.mark.zenoh
@needs_netns
def test_cleanup_also_on_failure():
    lab = NetnsLab(2)
    with pytest.raises(RuntimeError, match="boom"), lab:
        p = lab.run_in(1, ["sleep", "60"])
        raise RuntimeError("boom")
    assert p.poll() is not None
    assert lab.leftovers() == []
    lab.close()  # twice is harmless
