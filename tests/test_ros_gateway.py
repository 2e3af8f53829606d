"""`swarmpath ros`: a recording played over Zenoh as rmw_zenoh_cpp puts it, heard by a plain Zenoh
session on loopback (a router of our own, multicast scouting off) as a ROS 2 node on rmw_zenoh would."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import zenoh
from processes import wait_until
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_typestore

from agent.zenoh.config import make_config
from deploy.cli import main as cli_main
from deploy.launch.supervisor import free_port
from deploy.ros import keys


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
        args = ["ros", str(recording), "--connect", router, "--speed", "0", "--wait-subscribers", "20"]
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


def test_a_source_that_is_neither_a_recording_nor_a_run_is_refused(tmp_path, capsys):
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"hello")
    assert cli_main(["ros", str(bad)]) == 2
    assert "not an MCAP recording" in capsys.readouterr().err
    assert cli_main(["ros", str(tmp_path)]) == 2
    assert "no result.json" in capsys.readouterr().err
    assert cli_main(["ros", str(tmp_path / "missing.mcap")]) == 2
    assert "missing.mcap" in capsys.readouterr().err
