"""Authenticated local runs: who can join a run's router, and what a robot's certificate cannot do.

A run on loopback joined by hand with its credentials (deploy/launch/credentials.py; `--run DIR`, the
way `swarmpath run` connects its own children): robots 0-5 alone in their processes, 6-29 packed. An
outsider without the run's certificate never sees a sample. An insider holding robot 3's real
certificate tries every operation that belongs to the world, the monitor or another robot, and after
them the swarm's tree is still the reference planner's. `swarmpath run` itself is checked for what it
writes (creds 0700, keys 0600, run.json, tls endpoint) and for --insecure's warning.
"""

from __future__ import annotations

import contextlib
import json
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgpack
import pytest
import zenoh
from processes import Procs, wait_until
from worlds import random_scenario

from agent.core.paper.wire import encode
from agent.core.types import NodeReport, SafetyClass, StateMessage
from agent.protocol.keys import Keys, batch_range, robot_id
from agent.protocol.messages import READING_VERSION, MessageError, pack
from agent.protocol.notice import move_request
from agent.protocol.report_batch import decode_report_batch, is_report_batch
from agent.protocol.reports import Stats, decode_report, encode_report
from agent.zenoh.config import config_dict
from deploy.hosts.certs import CertSpec, issue
from deploy.hosts.security import KEY_RATE, ca_path, client_tls
from deploy.launch import credentials
from deploy.launch.supervisor import free_port
from sim_world.reference.paper import compare, plan
from sim_world.scenario import parse_scenario
from sim_world.world import World

SWARM = "auth"
N = 30
LONE, PACKED = list(range(6)), list(range(6, N))
INSIDER, VICTIM, PACKED_VICTIM = 3, 4, 10  # robot 3's certificate attacks robot 4 and packed robot 10
QUIET = 2.0  # [s] a forged sample that was going to arrive has arrived by then
CLI = [sys.executable, "-m", "deploy.cli"]
K = Keys(SWARM)

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]


def scenario_dict() -> dict:
    d = random_scenario(5, N, 2.0, 0.5, "euclidean", False)
    d["comm_range"] = 1.3  # [m] a connected swarm: most robots have a route
    return d


def reference():
    s = parse_scenario(scenario_dict())
    return plan(World(s), s.obj, s.cost, s.goal)


class Inbox:
    """Samples collected on Zenoh's thread; the test waits on its own with a deadline."""

    def __init__(self) -> None:
        self.items: list[tuple[str, str, bytes]] = []  # (kind, key, payload)
        self._cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._cv:
            self.items.append((str(sample.kind), str(sample.key_expr), sample.payload.to_bytes()))
            self._cv.notify_all()

    def saw(self, pred, timeout: float) -> bool:
        """Does some sample satisfy pred within timeout seconds?"""
        with self._cv:
            return self._cv.wait_for(lambda: any(pred(*i) for i in self.items), timeout)


class Run:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs = Procs(root)
        (root / "world.json").write_text(json.dumps(scenario_dict()))
        groups = [(f"robot-{i}", [i]) for i in LONE] + [(f"agents-{len(LONE)}", PACKED)]
        self.creds = credentials.make_credentials(root, SWARM, groups, batched=True)  # as `run` does
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        self.creds.write_configs(self.endpoint)
        credentials.write_run_file(root, self.endpoint, SWARM, insecure=False)

    def start(self, before_monitor: Callable[[], None] = lambda: None) -> dict:
        eof = "--stdin-eof-exit"
        router = [*CLI, "router", "--listen", self.endpoint, "--cfg", str(self.creds.cfg("router")), eof]
        self.procs.start("router", router)
        self.procs.start(
            "world", [*CLI, "world", str(self.root / "world.json"), "--run", str(self.root), eof]
        )
        ids = f"0-{N - 1}"
        self.procs.start("agents", [*CLI, "agents", "--run", str(self.root), "--ids", ids, eof], timeout=120)
        argv = [
            *CLI,
            "monitor",
            "--run",
            str(self.root),
            "--out",
            str(self.root / "monitor"),
            "--progress",
            "json",
        ]
        before_monitor()
        mon = self.procs.start("monitor", [*argv, "--max-wait", "60", eof])
        while not (line := mon.stdout.readline().decode()).startswith("result "):
            assert line, (self.root / "monitor.log").read_text()
        return json.loads((self.root / "monitor" / "result.json").read_text())

    def session(self, cn: str) -> zenoh.Session:
        return zenoh.open(credentials.run_client_config(self.root, cn))

    def observe(self, tag: str) -> dict:
        """The swarm's tree now, as an observer with the monitor's identity writes it."""
        out = self.root / tag
        argv = [sys.executable, "-m", "deploy.observe.observer", "--cfg", str(self.creds.cfg("monitor")),
                "--swarm", SWARM, "--alive", str(N), "--out", str(out), "--wait", "60"]  # fmt: skip
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=90, check=False)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return json.loads((out / "result.json").read_text())


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    r = Run(tmp_path_factory.mktemp("authrun"))
    try:
        result = r.start()
        assert result["converged"] and compare(result, reference()) == []
        yield r
    finally:
        r.procs.close()


def _foreign(conf: dict) -> bool:
    """Can a client with this config open a session and see any state sample within QUIET seconds?"""
    conf = {**conf, "connect": {**conf["connect"], "timeout_ms": 2000, "exit_on_failure": True}}
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError:
        return False
    with session:
        inbox = Inbox()
        sub = session.declare_subscriber(K.state_all, inbox)
        seen = inbox.saw(lambda *_: True, QUIET)
        del sub
    return seen


def test_a_local_process_without_the_runs_certificate_cannot_join(run, tmp_path):
    ca = str(ca_path(run.creds.dir))
    no_cert = config_dict("client", connect=[run.endpoint], tls={"root_ca_certificate": ca})
    assert not _foreign(no_cert)
    other = tmp_path / "other"
    issue([CertSpec(f"robot-{INSIDER}", dns_names=("localhost",), ip_addresses=("127.0.0.1",))], other)
    tls = client_tls(other, f"robot-{INSIDER}") | {"root_ca_certificate": ca}  # the right name, another CA
    assert not _foreign(config_dict("client", connect=[run.endpoint], tls=tls))
    plain = run.endpoint.replace("tls/", "tcp/")
    assert not _foreign(config_dict("client", connect=[plain]))
    # the run's own certificate does see the swarm: the checks above were not blind
    assert _foreign(json.loads(run.creds.cfg(f"robot-{INSIDER}").read_text()))


def _lie(rid: int) -> bytes:
    return encode(StateMessage(round=10**6 + rid, cls=SafetyClass.S, cost=0.0, hops=0, seq=0))


def test_a_robots_certificate_cannot_act_for_the_world_the_monitor_or_another_robot(run):
    with run.session("monitor") as mon, run.session(f"robot-{INSIDER}") as bad:
        seen, tokens = Inbox(), Inbox()
        subs = [
            mon.declare_subscriber(K.all, seen),
            mon.liveliness().declare_subscriber(f"{K.base}/**", tokens, history=True),
        ]
        truth = [r.ok.payload.to_bytes() for r in mon.get(K.truth, timeout=5) if r.ok]
        assert len(truth) == 1  # the monitor's identity reads ground truth

        # the world's admin operations and its ground truth
        for op, args in [("remove", {"id": VICTIM}), ("add", {"x": 1.0, "y": 0.5, "heading": 0.0}),
                         ("start", {}), ("door", {"name": "d", "closed": True})]:  # fmt: skip
            replies = list(bad.get(K.admin(op), payload=pack(args), timeout=2))
            assert not [r for r in replies if r.ok], op
        assert not [r for r in bad.get(K.truth, timeout=2) if r.ok]

        # another robot's control, state, batch, liveliness, sensing and motion
        stop = pack({"stop": True})
        forged = [
            (K.control(VICTIM), stop),
            (K.control(PACKED_VICTIM), stop),
            (K.control(INSIDER), stop),  # not even its own: control is the operator's
            (K.state(VICTIM), _lie(VICTIM)),
            (K.state(PACKED_VICTIM), _lie(PACKED_VICTIM)),
            (K.batch(PACKED[0], PACKED[-1]), _lie(PACKED_VICTIM)),
            (K.sense(VICTIM), pack({"v": READING_VERSION, "ep": 0, "sv": 10**6, "nb": [], "ob": [9.0, 0.0]})),
            (K.actuator(VICTIM), pack(move_request(0.05, 0.0, 0.0, 0))),  # move another robot
            (K.actuator(PACKED_VICTIM), pack(move_request(0.05, 0.0, 0.0, 0))),
        ]
        for key, payload in forged:
            bad.put(key, payload)
        fake = [
            bad.liveliness().declare_token(K.alive(PACKED_VICTIM)),  # a packed robot has none of its own
            bad.liveliness().declare_token(K.gone(PACKED_VICTIM)),  # "robot 10 was killed"
            bad.liveliness().declare_token(K.gone(VICTIM)),
            bad.liveliness().declare_token(K.alive(N + 7)),  # a robot that does not exist
        ]
        # what one session sends crosses the router in order: once its own key's marker is in, every
        # forged sample before it had its chance to arrive too
        bad.put(K.report(INSIDER), b"marker")
        assert seen.saw(lambda kind, key, payload: (key, payload) == (K.report(INSIDER), b"marker"), 10)
        sent = {(k, p) for k, p in forged}
        assert not seen.saw(lambda kind, key, payload: (key, payload) in sent, QUIET)
        named = {K.alive(PACKED_VICTIM), K.gone(PACKED_VICTIM), K.gone(VICTIM), K.alive(N + 7)}
        assert not tokens.saw(lambda kind, key, payload: key in named, 0)

        # the world is as it was, and so is every robot
        after = [r.ok.payload.to_bytes() for r in mon.get(K.truth, timeout=5) if r.ok]
        del subs, fake
    assert _ops(after[0]) == _ops(truth[0])
    assert compare(run.observe("after-insider"), reference()) == []


def _ops(truth: bytes) -> list:
    from agent.protocol.messages import unpack_map

    return unpack_map(truth, "truth")["ops"]


def test_the_operator_joins_with_run_dir_and_a_bad_run_dir_is_one_line(run, tmp_path):
    ok = subprocess.run([*CLI, "inject", "--run", str(run.root), "door", "d", "open"],
                        capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert ok.returncode == 0 and "door d open" in ok.stdout, ok.stdout + ok.stderr
    for bad in (tmp_path / "missing", run.creds.dir):  # no run there; a folder that is not a run
        proc = subprocess.run([*CLI, "inject", "--run", str(bad), "door", "d", "open"],
                              capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "--run" in proc.stderr, proc.stderr
    part = subprocess.run([*CLI, "agents", "--run", str(run.root), "--ids", str(PACKED_VICTIM)],
                          capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert part.returncode == 2 and "start them together" in part.stderr, part.stderr


# ---------------------------------------------------------------------------------------------------------
# `swarmpath run` itself


def _run(tmp_path: Path, *flags: str) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp_path / "out"
    (tmp_path / "s.json").write_text(json.dumps(random_scenario(2, 12, 2.0, 0.5, "euclidean", False)))
    argv = [*CLI, "run", str(tmp_path / "s.json"), "--out", str(out), "--verify", "--swarm", "r1", *flags]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=180, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc, out


def test_swarmpath_run_makes_private_credentials_and_says_where_its_router_is(tmp_path):
    proc, out = _run(tmp_path, "--agents-per-process", "4")
    assert "WARNING" not in proc.stderr
    info = json.loads((out / "run.json").read_text())
    assert (
        info["insecure"] is False and info["swarm"] == "r1" and info["endpoint"].startswith("tls/127.0.0.1:")
    )
    creds = out / info["creds"]
    assert stat.S_IMODE(creds.stat().st_mode) == 0o700
    names = {p.name for p in creds.iterdir()}
    assert {"agents-0.sign", "agents-2.key", "operator.crt", "world.json5", "roster.json"} <= names
    assert "ca.key" not in names  # nobody can issue another identity for this run
    for p in creds.iterdir():
        if p.suffix in (".key", ".sign"):
            assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    router = json.loads((creds / "router.yaml").read_text())  # JSON, read as YAML by Zenoh
    assert router["listen"]["endpoints"] == [info["endpoint"]]
    assert router["transport"]["link"]["tls"]["enable_mtls"] is True
    assert router["access_control"]["default_permission"] == "deny"
    roster = json.loads((creds / "roster.json").read_text())
    assert [s["ids"] for s in roster["signers"]] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]


def test_swarmpath_run_insecure_warns_and_makes_no_credentials(tmp_path):
    (tmp_path / "out" / "creds").mkdir(parents=True)  # an earlier run's: not left to look valid
    proc, out = _run(tmp_path, "--insecure")
    assert proc.stderr.startswith("swarmpath: WARNING: --insecure") and "any process" in proc.stderr
    info = json.loads((out / "run.json").read_text())
    assert info["insecure"] is True and info["creds"] is None and info["endpoint"].startswith("tcp/")
    assert not (out / "creds").exists()


def _forged_report(rnd: int, changed: int | None = None) -> bytes:
    """Robot INSIDER's report at round rnd, changed then (or at `changed`): cost 0, no neighbours."""
    node = NodeReport(INSIDER, rnd, SafetyClass.S, 1.0, None, 0.0, None, 0, ())
    stats = Stats(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)
    return encode_report(node, changed=rnd if changed is None else changed, sense_version=None, stats=stats)


class _OwnRound:
    """The round of robot INSIDER's own signed state messages, as its certificate hears them (its round
    travels modulo 128: read near the one before). Zenoh's thread only notes it."""

    def __init__(self) -> None:
        self.round = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        from agent.signing.envelope import parse_core

        with contextlib.suppress(Exception):  # not an envelope: nothing to note
            core = msgpack.unpackb(sample.payload.to_bytes())[2]
            self.round = parse_core(core, self.round)[4].round


def test_an_insiders_forged_reports_are_refused_counted_and_the_result_stays_true(tmp_path):
    """The attacks of issue 26: robot 3's certificate puts reports on report/3 with round = changed =
    2^62 (malformed: past MAX_ROUND), with rounds a million ahead (past the round pace,
    deploy/observe/pace.py), and 5 rounds past the round of robot 3's own signed state messages, which it
    hears, saying cost 0 since 3 rounds before them (what those messages contradict; without the check
    the result showed it), from before the monitor
    starts until it has its result. The monitor refuses and counts all three, converges, and its
    result's rounds and tree, robot 3's cost among them, are the honest swarm's."""
    r = Run(tmp_path)
    stop, sent = threading.Event(), [0]
    own = _OwnRound()

    def forge() -> None:
        with r.session(f"robot-{INSIDER}") as bad:
            sub = bad.declare_subscriber(K.state(INSIDER), own)
            while not stop.wait(0.02):
                sent[0] += 1
                kind = sent[0] % 3
                rnd = own.round
                payload = (
                    _forged_report(2**62 if kind == 0 else 10**6 + sent[0], None)
                    if kind < 2
                    else _forged_report(rnd + 5, max(0, rnd - 3))  # ahead: the honest ones look older
                )
                bad.put(K.report(INSIDER), payload)
            sub.undeclare()

    forger = threading.Thread(target=forge, daemon=True)
    try:
        result = r.start(before_monitor=forger.start)
    finally:
        stop.set()
        forger.join(10)
        r.procs.close()
    assert sent[0] > 10
    assert result["converged"] and compare(result, reference()) == []
    assert result["rounds"] < 1000
    refused = result["totals"]["refused_reports"]
    assert refused.get("report", 0) > 0 and refused.get("report_round", 0) > 0, refused
    assert refused.get("signed_state", 0) > 0 and own.round > 0, refused
    assert "state_signature" not in refused, refused


class _Rounds:
    """The highest round the swarm's reports (robots alone and packed batches) have shown, and how many
    samples of one key came (on Zenoh's threads)."""

    def __init__(self, counted: str) -> None:
        self.top, self.count, self.counted = 0, 0, counted
        self._lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        rnd = None
        try:
            if key.startswith(K.base + "/reports/"):
                lo, hi = batch_range(key)
                rnd = decode_report_batch(payload, lo, hi).round if is_report_batch(payload) else None
            elif key.startswith(K.base + "/report/"):
                rep = decode_report(payload, robot_id(key))
                rnd = None if rep is None else rep.round
        except (MessageError, ValueError):
            pass
        with self._lock:
            if key == self.counted:
                self.count += 1
            if rnd is not None:
                self.top = max(self.top, rnd)


def test_a_flood_of_an_insiders_own_state_is_cut_at_the_router_and_the_rounds_go_on(run):
    """The attack of issue 26: robot 3's certificate puts its state key as fast as it can (hundreds of
    thousands a second here). The router lets through at most KEY_RATE of them a second (its
    `downsampling`), and the swarm's rounds keep going: 100 more rounds within 20 s (without the limit a
    swarm like this one ran 1-2 rounds a second under the flood; `python -m deploy.experiments.bench
    flood` measures it)."""
    with run.session("monitor") as mon, run.session(f"robot-{INSIDER}") as bad:
        seen = _Rounds(K.state(INSIDER))
        subs = [mon.declare_subscriber(k, seen) for k in (K.report_all, K.report_batch_all, K.state(INSIDER))]
        assert wait_until(lambda: seen.top > 0, 20)
        stop, sent = threading.Event(), [0]

        def flood() -> None:
            pub = bad.declare_publisher(K.state(INSIDER))
            payload = _lie(INSIDER)
            while not stop.is_set():
                for _ in range(1000):
                    pub.put(payload)
                sent[0] += 1000

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        try:
            assert wait_until(lambda: sent[0] >= 50_000, 20)
            t0, start, got0 = time.monotonic(), seen.top, seen.count
            assert wait_until(lambda: seen.top >= start + 100, 20), (seen.top - start, sent[0])
            elapsed = time.monotonic() - t0
            assert seen.count - got0 <= KEY_RATE * elapsed * 1.5 + 1000  # the router's cut
            assert sent[0] > 2 * (KEY_RATE * elapsed)  # it was a flood: most of it went nowhere
        finally:
            stop.set()
            flooder.join(10)
        del subs
