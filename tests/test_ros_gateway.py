"""`swarmpath ros`: a recording played over Zenoh as rmw_zenoh_cpp puts it, heard by a plain Zenoh
session on loopback (a router of our own, multicast scouting off) as a ROS 2 node on rmw_zenoh would."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from processes import wait_until
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_typestore

from agent.ros import keys
from agent.zenoh.config import make_config
from deploy.cli import main as cli_main
from deploy.launch.supervisor import free_port
from deploy.ros import messages as rm
from deploy.ros.gateway import Gateway, items_of


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("gw")
    mcap = tmp / "fig8.mcap"
    args = ["run", "fig8_doors", "--transport", "memory", "--out", str(tmp / "out"), "--mcap", str(mcap)]
    assert cli_main(args) == 0
    return mcap


def _recorded(mcap: Path) -> list[tuple[str, str, bytes]]:
    reader = McapReader(mcap)
    reader.open()
    try:
        return [(c.topic, c.msgtype, bytes(d)) for c, _t, d in reader.messages(reader.connections)]
    finally:
        reader.close()


class Listener:
    """A plain Zenoh client that keeps every sample and every liveliness token it hears."""

    def __init__(self, endpoint: str, domain: int) -> None:
        self.session = zenoh.open(make_config("client", connect=[endpoint]))
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.tokens: set[str] = set()
        self._subs = [
            self.session.declare_subscriber(f"{domain}/**", self._on_sample),
            self.session.liveliness().declare_subscriber(f"{keys.ADMIN_SPACE}/{domain}/**", self._on_token),
        ]

    def _on_sample(self, s: zenoh.Sample) -> None:
        att = s.attachment.to_bytes() if s.attachment is not None else None
        with self.lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes(), att))

    def _on_token(self, s: zenoh.Sample) -> None:
        if s.kind == zenoh.SampleKind.PUT:
            with self.lock:
                self.tokens.add(str(s.key_expr))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("router", listen=[endpoint])):
        yield endpoint


@pytest.mark.zenoh
@pytest.mark.parametrize(("distro", "domain"), [("jazzy", 0), ("humble", 17)])
def test_a_recording_reaches_a_zenoh_subscriber_as_rmw_zenoh_puts_it(
    recording, router, distro, domain, capsys
):
    want = _recorded(recording)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    listener = Listener(router, domain)
    try:
        args = ["ros", str(recording), "--ros-connect", router, "--speed", "0", "--wait-subscribers", "20"]
        assert cli_main([*args, "--domain", str(domain), "--distro", distro, "--node", "gw"]) == 0
        assert f"put {len(want)} messages" in capsys.readouterr().out
        assert wait_until(lambda: len(listener.samples) >= len(want), 20), (len(listener.samples), len(want))
        with listener.lock:
            got, tokens = list(listener.samples), set(listener.tokens)
    finally:
        listener.close()

    def hash_of(msgtype: str) -> str:
        return keys.NO_TYPE_HASH if distro == "humble" else ts.hash_rihs01(msgtype)

    assert [(k, p) for k, p, _a in got] == [
        (keys.data_key(domain, topic, msgtype, hash_of(msgtype)), cdr) for topic, msgtype, cdr in want
    ]
    per_key: dict[str, list[tuple[int, bytes]]] = {}
    for key, _p, att in got:
        assert att is not None
        seq, _stamp, gid = keys.parse_attachment(att)
        per_key.setdefault(key, []).append((seq, gid))
    gids = set()
    for key, seen in per_key.items():
        assert [s for s, _g in seen] == list(range(1, len(seen) + 1)), key  # from 1, one more per put
        assert len({g for _s, g in seen}) == 1, key  # one publisher, one GID
        gids.add(seen[0][1])
    assert len(gids) == len(per_key)
    # the graph: the node, and a publisher per topic with its type and hash
    [node] = [t for t in tokens if "/NN/" in t]
    assert node.startswith(f"@ros2_lv/{domain}/") and node.endswith("/NN/%/%/gw")
    pubs = {t.split("/MP/%/%/gw/")[1] for t in tokens if "/MP/" in t}
    topics = {topic: msgtype for topic, msgtype, _c in want}
    assert pubs == {
        f"{keys.mangle(topic)}/{keys.dds_type(msgtype)}/{hash_of(msgtype)}/{keys.Qos().text()}"
        for topic, msgtype in topics.items()
    }


@pytest.mark.zenoh
def test_a_playback_ends_only_once_its_router_has_taken_every_message(recording, procs):
    """A stalled router (SIGSTOP) takes nothing: a playback that closed its session then lost the
    messages still queued (CI saw 16 of 205 arrive). It waits for the router's receipt instead."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = procs.start("router", [sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint])
    listener = Listener(endpoint, 0)
    asked: list[str] = []  # a wildcard queryable elsewhere must not be what answers the receipt
    anything = listener.session.declare_queryable("**", lambda q: asked.append(str(q.key_expr)))
    want = _recorded(recording)
    topics, items = items_of(recording, 0.1)
    done = threading.Event()
    outcome: list[object] = []
    stopped = False
    try:
        with zenoh.open(make_config("client", connect=[endpoint])) as session:
            gw = Gateway(session, domain=0, humble=False, node="gw")
            for topic, msgtype in sorted(topics.items()):
                gw.publisher(topic, msgtype)
            assert gw.matched.wait(20)
            os.kill(router.pid, signal.SIGSTOP)
            stopped = True

            def play() -> None:
                try:
                    outcome.append(gw.play(items, 0, threading.Event()))
                    outcome.append(gw.delivered(60, threading.Event()))
                except Exception as exc:  # noqa: BLE001 -- the assertion below shows it
                    outcome.append(exc)
                finally:
                    done.set()

            player = threading.Thread(target=play)
            player.start()
            assert not done.wait(4), outcome  # no receipt while the router takes nothing
            os.kill(router.pid, signal.SIGCONT)
            stopped = False
            player.join(60)
        assert outcome == [len(want), True]
        assert asked == []
        assert wait_until(lambda: len(listener.samples) >= len(want), 20), (len(listener.samples), len(want))
        with listener.lock:
            assert [p for _k, p, _a in listener.samples] == [cdr for _t, _m, cdr in want]
    finally:
        if stopped:
            os.kill(router.pid, signal.SIGCONT)
        anything.undeclare()
        listener.close()


@pytest.mark.zenoh
def test_a_playback_whose_router_is_gone_has_no_receipt(recording, procs):
    """Puts into a session that lost its router went nowhere: the query that would be their receipt
    finds no route and ends at once, which must not read as delivered."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = procs.start("router", [sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint])
    _topics, items = items_of(recording, 0.1)
    with zenoh.open(make_config("client", connect=[endpoint])) as session:
        gw = Gateway(session, domain=0, humble=False, node="gw")
        assert wait_until(lambda: bool(session.info.routers_zid()), 20)
        assert gw.delivered(20, threading.Event())  # a live router answers
        os.kill(router.pid, signal.SIGKILL)
        router.wait(20)
        assert wait_until(lambda: not session.info.routers_zid(), 20)
        gw.play(items, 0, threading.Event())
        assert not gw.delivered(20, threading.Event())


def test_a_source_that_is_neither_a_recording_nor_a_run_is_refused(tmp_path, capsys):
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"hello")
    assert cli_main(["ros", str(bad)]) == 2
    assert "not an MCAP recording" in capsys.readouterr().err
    assert cli_main(["ros", str(tmp_path)]) == 2
    assert "no result.json" in capsys.readouterr().err
    assert cli_main(["ros", str(tmp_path / "missing.mcap")]) == 2
    assert "missing.mcap" in capsys.readouterr().err
    assert cli_main(["ros"]) == 2
    assert "a SOURCE to play, or --live" in capsys.readouterr().err
    assert cli_main(["ros", str(bad), "--live"]) == 2
    assert "one of them" in capsys.readouterr().err
    assert cli_main(["ros", str(bad), "--connect", "tcp/127.0.0.1:1"]) == 2
    assert "the ROS side is --ros-connect" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.zenoh
def test_live_the_running_swarm_reaches_the_ros_side_with_the_operators_credentials(tmp_path, router, procs):
    """`swarmpath ros --live --run DIR`: an authenticated run kept up (--view), observed through its
    router with the operator's credentials, put on another router (the ROS side's)."""
    out = tmp_path / "run"
    with open(tmp_path / "run.log", "wb") as log:
        run = subprocess.Popen(
            [sys.executable, "-m", "deploy.cli", "run", "fig8_doors", "--out", str(out), "--view"],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    listener = Listener(router, 0)
    try:
        assert wait_until(lambda: (out / "result.json").exists() or run.poll() is not None, 180)
        assert run.poll() is None, (tmp_path / "run.log").read_text()
        result = json.loads((out / "result.json").read_text())
        assert result["converged"]
        procs.start(
            "ros",
            [sys.executable, "-m", "deploy.cli", "ros", "--live", "--run", str(out), "--ros-connect", router],
        )
        ts = get_typestore(Stores.ROS2_HUMBLE)
        robots_key = keys.data_key(0, rm.ROBOTS, rm.TYPES[rm.ROBOTS], ts.hash_rihs01(rm.TYPES[rm.ROBOTS]))

        def summary_path() -> list[str] | None:
            with listener.lock:
                latest = [p for k, p, _a in listener.samples if k == robots_key][-1:]
            if not latest:
                return None
            diag = ts.deserialize_cdr(latest[0], rm.TYPES[rm.ROBOTS])
            [summary] = [s for s in diag.status if s.name == rm.SUMMARY]
            return {kv.key: kv.value for kv in summary.values}["path"].split()

        want = [str(i) for i in result["path"]]
        assert wait_until(lambda: summary_path() == want, 60), summary_path()
        with listener.lock:
            got, tokens = list(listener.samples), set(listener.tokens)
        assert all(a is not None and len(a) == keys.ATTACHMENT_SIZE for _k, _p, a in got)
        assert {k.split("/")[1] for k, _p, _a in got} >= {"tf", "swarmpath"}
        assert any(t.endswith("/NN/%/%/swarmpath") for t in tokens)
    finally:
        listener.close()
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGINT)  # as Ctrl-C: the run ends every process it started
        try:
            run.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
