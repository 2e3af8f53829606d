"""The inventory: what it accepts, what it rejects (naming the field), and what it derives for a host."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import zenoh

from agent.protocol.keys import Keys
from deploy.cli import main as cli_main
from deploy.hosts.inventory import (
    Endpoint,
    InventoryError,
    client_config,
    identities,
    load_inventory,
    parse_inventory,
    plan_host,
    router_config,
    router_names,
)

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "deploy" / "inventory.example.toml"


def valid() -> dict:
    return {
        "swarm": "lab",
        "robot_count": 6,
        "security": {"mode": "tls", "cert_dir": "certs"},
        "zenoh": {"lease_ms": 2000},
        "world": {"host": "a", "scenario": "fig5_simple"},
        "monitor": {"host": "a"},
        "hosts": [
            {"name": "a", "address": "10.1.0.1", "listen": ["tls/0.0.0.0:7447"]},
            {"name": "b", "address": "10.1.0.2", "connect": ["a"], "robots": "0-3", "agents_per_process": 2},
            {"name": "r4", "address": "10.1.0.4", "router": False, "connect": ["b", "a"], "robot": 4},
            {"name": "r5", "address": "r5.lab", "router": False, "connect": ["a"], "robots": [5]},
        ],
    }


def parse(data: dict) -> object:
    return parse_inventory(data, where="inv.toml", base=Path("/srv/deploy"))


def _parent(data: dict, path: str) -> tuple:
    """The table (or list) holding the field at a dotted path such as "hosts.1.connect", and its key."""
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    target = data
    for k in keys[:-1]:
        target = target[k]
    return target, keys[-1]


def with_(path: str, value) -> dict:
    data = valid()
    target, key = _parent(data, path)
    target[key] = value
    return data


def without(path: str) -> dict:
    data = valid()
    target, key = _parent(data, path)
    del target[key]
    return data


def test_example_inventory_is_valid_and_every_config_opens_as_a_zenoh_config():
    inv = load_inventory(EXAMPLE)
    assert inv.swarm == "lab" and len(inv.robots) == inv.robot_count == 101
    for h in inv.hosts:
        for p in plan_host(inv, h.name):
            zenoh.Config.from_json5(json.dumps(p.config))  # Zenoh's own parser accepts every key


def test_valid_inventory_model():
    inv = parse(valid())
    a, b, r4, r5 = inv.hosts
    assert a.endpoint == Endpoint("tls", "10.1.0.1", 7447)  # wildcard listen, reached at the address
    assert b.listen == (Endpoint("tls", "10.1.0.2", 7447),)  # the default listen endpoint
    assert b.robots == (0, 1, 2, 3) and b.agent_groups() == [(0, 1), (2, 3)]
    assert r4.router is False and r4.robots == (4,) and r4.endpoint is None
    assert r5.address == "r5.lab"
    assert inv.security.cert_dir == Path("/srv/deploy/certs")
    assert inv.world_host == "a" and inv.scenario == "fig5_simple" and inv.monitor_host == "a"


def test_identities_one_per_process():
    cns = [i.cn for i in identities(parse(valid()))]
    assert cns == [
        "router-a",
        "router-b",
        "agents-b-0",
        "agents-b-1",
        "robot-4",
        "robot-5",
        "world",
        "monitor",
    ]


def test_plan_host_order_and_configs():
    inv = parse(valid())
    assert [(p.kind, p.name, p.identity.cn) for p in plan_host(inv, "a")] == [
        ("router", "router", "router-a"), ("world", "world", "world"), ("monitor", "monitor", "monitor"),
    ]  # fmt: skip
    b = plan_host(inv, "b")
    assert [(p.name, p.robots) for p in b] == [("router", ()), ("agents-0", (0, 1)), ("agents-1", (2, 3))]
    assert [(p.name, p.identity.cn) for p in plan_host(inv, "r4")] == [("agents-0", "robot-4")]


def test_router_config():
    inv = parse(valid())
    cfg = router_config(inv, "b")
    assert cfg["mode"] == "router"
    assert cfg["listen"]["endpoints"] == ["tls/10.1.0.2:7447"]
    assert cfg["connect"]["endpoints"] == ["tls/10.1.0.1:7447"]  # a's wildcard, at a's address
    assert cfg["scouting"]["multicast"]["enabled"] is False
    assert cfg["transport"]["link"]["tx"]["lease"] == 2000
    tls = cfg["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert tls["listen_certificate"] == tls["connect_certificate"] == "/srv/deploy/certs/router-b.crt"
    assert tls["root_ca_certificate"] == "/srv/deploy/certs/ca.crt"
    assert cfg["access_control"]["enabled"] is True
    assert cfg["access_control"]["default_permission"] == "deny"
    with pytest.raises(InventoryError, match="router = false"):
        router_config(inv, "r4")


def test_client_config_endpoints_and_identity():
    inv = parse(valid())
    own = client_config(inv, "b", "agents-b-1")
    assert own["mode"] == "client" and own["connect"]["endpoints"] == ["tls/10.1.0.2:7447"]
    tls = own["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True  # or the client sends no certificate
    assert tls["connect_certificate"].endswith("/agents-b-1.crt") and "listen_certificate" not in tls
    robot = client_config(inv, "r4", "robot-4")  # no router: the connect hosts, as a fail-over list
    assert robot["connect"]["endpoints"] == ["tls/10.1.0.2:7447", "tls/10.1.0.1:7447"]


def test_router_certificate_names():
    inv = parse(valid())
    assert router_names(inv, inv.host("a")) == (["a", "localhost"], ["127.0.0.1", "10.1.0.1"])


def test_tcp_lab_on_loopback_has_no_tls_and_no_access_control():
    data = valid()
    data["security"] = {"mode": "tcp"}
    data["hosts"] = [
        {"name": "a", "address": "127.0.0.1", "listen": ["tcp/127.0.0.1:7447"], "robots": "0-2"},
        {
            "name": "b",
            "address": "127.0.0.1",
            "listen": ["tcp/127.0.0.1:7448"],
            "connect": ["a"],
            "robots": "3-5",
        },
    ]
    inv = parse(data)
    cfg = router_config(inv, "b")
    assert cfg["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert "access_control" not in cfg and "tls" not in cfg["transport"]["link"]
    assert "tls" not in client_config(inv, "a", "world").get("transport", {}).get("link", {})


def test_big_host_raises_max_sessions():
    data = valid()
    data["robot_count"] = 1200
    data["hosts"][1]["robots"] = "0-1199"
    data["hosts"][1]["agents_per_process"] = 1
    data["hosts"] = data["hosts"][:2]
    assert router_config(parse(data), "b")["transport"]["unicast"]["max_sessions"] >= 1200


@pytest.mark.parametrize(
    "data, where, text",
    [
        (with_("swarm", "a/b"), "swarm", "one key chunk"),
        (with_("swarm", "lab.v2"), "swarm", "one key chunk"),  # Keys() would refuse it at run time
        (with_("swarm", ""), "swarm", "non-empty string"),
        (without("security"), "security", "missing required field"),
        (with_("security.mode", "ssl"), "security.mode", '"tls" or "tcp"'),
        (without("security.cert_dir"), "security.cert_dir", "needs certificates"),
        (with_("security.cert", "x"), "security.cert", "did you mean 'cert_dir'"),
        (with_("zenoh.lease_ms", 10), "zenoh.lease_ms", ">= 100"),
        (with_("zenoh.lease", 10), "zenoh.lease", "did you mean 'lease_ms'"),
        (with_("hosts", []), "hosts", "at least one"),
        (with_("hosts.0.name", "A_1"), "hosts[0].name", "DNS label"),
        (with_("hosts.1.name", "a"), "hosts[1].name", "duplicate host name 'a'"),
        (with_("hosts.0.address", "0.0.0.0"), "hosts[0].address", "reach this host"),
        (with_("hosts.0.address", "bad address"), "hosts[0].address", "IP address or a DNS name"),
        (with_("hosts.0.listen", ["tls/10.1.0.1"]), "hosts[0].listen[0]", "<tls|tcp>/<address>:<port>"),
        (with_("hosts.0.listen", ["udp/10.1.0.1:7447"]), "hosts[0].listen[0]", "tls or tcp"),
        (with_("hosts.0.listen", ["tcp/10.1.0.1:7447"]), "hosts[0].listen[0]", "expected a tls/ endpoint"),
        (with_("hosts.0.listen", ["tls/10.1.0.1:70000"]), "hosts[0].listen[0]", "1..65535"),
        (with_("hosts.0.listen", []), "hosts[0].listen", "at least one endpoint"),
        (with_("hosts.1.listen", ["tls/10.1.0.1:7447"]), "hosts[1].listen[0]", "already host 'a'"),
        (with_("hosts.2.listen", ["tls/10.1.0.4:7447"]), "hosts[2].listen", "router = false listens"),
        (with_("hosts.2.connect", []), "hosts[2].connect", "needs the routers"),
        (with_("hosts.1.connect", ["x"]), "hosts[1].connect[0]", "no host named 'x' (hosts: a, b, r4, r5)"),
        (with_("hosts.1.connect", ["b"]), "hosts[1].connect[0]", "itself"),
        (with_("hosts.1.connect", ["r4"]), "hosts[1].connect[0]", "router = false"),
        (with_("hosts.1.connect", ["a", "a"]), "hosts[1].connect", "listed twice"),
        (with_("hosts.1.connect", []), "hosts", "not linked to 'a'"),
        (with_("hosts.1.robots", "3-1"), "hosts[1].robots", "first <= last"),
        (with_("hosts.1.robots", "0..3"), "hosts[1].robots", 'range like "0-49"'),
        (with_("hosts.1.robots", ["0-3", 2]), "hosts[1].robots", "listed twice: 2"),
        (with_("hosts.1.robots", -1), "hosts[1].robots", ">= 0"),
        (with_("hosts.1.robots", ["0-2", True]), "hosts[1].robots[1]", "robot id"),
        (with_("hosts.1.robot", 1), "hosts[1].robot", "not both"),
        (with_("hosts.3.robots", [4]), "hosts[3].robots", "robot 4 is already on host 'r4'"),
        (with_("hosts.1.agents_per_process", 0), "hosts[1].agents_per_process", ">= 1"),
        (with_("hosts.1.router", "yes"), "hosts[1].router", "true or false"),
        (with_("hosts.1.robts", "0-3"), "hosts[1].robts", "did you mean 'robots'"),
        (with_("robot_count", 5), "robot_count", "hosts run robots 5"),
        (with_("robot_count", 8), "robot_count", "no host runs robots 6, 7"),
        (with_("world.host", "z"), "world.host", "no host named 'z'"),
        (with_("world.scenario", "fig99"), "world.scenario", "no shipped scenario 'fig99'"),
        (with_("monitor", {"host": "a", "out": "x"}), "monitor.out", "unknown field"),
        (with_("security.mode", "tcp"), "hosts[0].listen[0]", "expected a tcp/ endpoint"),
    ],
)
def test_rejects_with_the_field_named(data, where, text):
    with pytest.raises(InventoryError) as e:
        parse(data)
    assert e.value.path == f"inv.toml: {where}"
    assert text in str(e.value)


def test_every_swarm_name_the_inventory_accepts_is_one_the_runtime_accepts():
    for name in ("lab", "lab_2", "Lab-3"):
        assert Keys(parse(with_("swarm", name)).swarm).swarm == name
    for name in ("lab.v2", "a b", "a*", "a/b"):
        with pytest.raises(ValueError):
            Keys(name)
        with pytest.raises(InventoryError):
            parse(with_("swarm", name))


def test_tcp_beyond_loopback_is_refused_unless_asked_for():
    data = {
        "swarm": "s",
        "security": {"mode": "tcp"},
        "hosts": [{"name": "a", "address": "10.1.0.1"}],
    }
    with pytest.raises(InventoryError, match=r"hosts\[0\].address: .*is for a lab on loopback"):
        parse(data)
    data["security"]["tcp_beyond_loopback"] = True
    assert parse(data).hosts[0].listen == (Endpoint("tcp", "10.1.0.1", 7447),)


def test_ipv6_endpoints():
    ep = Endpoint.parse("tls/[::1]:7447")
    assert ep.host == "::1" and str(ep) == "tls/[::1]:7447"
    data = copy.deepcopy(valid())
    data["hosts"][0] = {"name": "a", "address": "fd00::1", "listen": ["tls/[::]:7447"]}
    inv = parse(data)
    assert str(inv.hosts[0].endpoint) == "tls/[fd00::1]:7447"


def test_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('swarm = "x"\nswarm = "y"\n')
    with pytest.raises(InventoryError, match="bad.toml: invalid TOML"):
        load_inventory(bad)
    with pytest.raises(InventoryError, match="cannot read file"):
        load_inventory(tmp_path / "missing.toml")
    bad.write_text('swarm = "x"\n[security]\nmode = "tls"\ncert_dir = "c"\n[[hosts]]\nname = "a"\n')
    with pytest.raises(InventoryError, match=r"^bad.toml: hosts\[0\].address: missing required field$"):
        load_inventory(bad)


def test_relative_paths_are_relative_to_the_file(tmp_path):
    data = valid()
    data["world"]["scenario"] = "worlds/mine.json"
    (tmp_path / "inv.toml").write_text(_toml(data))
    inv = load_inventory(tmp_path / "inv.toml")
    assert inv.security.cert_dir == tmp_path / "certs"
    assert inv.scenario == str(tmp_path / "worlds" / "mine.json")
    assert inv.source == tmp_path / "inv.toml"


def _toml(data: dict) -> str:
    """Just enough TOML writing for these tests' inventories."""

    def value(v):
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()

    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, (dict, list))]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += [f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    for h in data["hosts"]:
        lines += ["[[hosts]]"] + [f"{kk} = {value(vv)}" for kk, vv in h.items()]
    text = "\n".join(lines) + "\n"
    assert tomllib.loads(text) == data
    return text


def test_cli_reports_a_bad_inventory_with_exit_2_and_no_traceback(tmp_path, capsys):
    data = with_("hosts.1.connect", ["x"])
    (tmp_path / "inv.toml").write_text(_toml(data))
    rc = cli_main(["certs", "--inventory", str(tmp_path / "inv.toml"), "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "inv.toml: hosts[1].connect[0]: no host named 'x'" in err and "Traceback" not in err
    assert not (tmp_path / "c").exists()


@pytest.mark.zenoh
def test_module_cli_check_and_configs(tmp_path):
    def run(*args: str) -> subprocess.CompletedProcess:
        argv = [sys.executable, "-m", "deploy.hosts.inventory", *args]
        return subprocess.run(argv, check=False, capture_output=True, text=True, cwd=REPO)

    ok = run("check", str(EXAMPLE))
    assert ok.returncode == 0 and "robot100 (10.213.0.100): clients of c, a" in ok.stdout
    out = tmp_path / "cfg"
    w = run("configs", str(EXAMPLE), "--name", "b", "--out", str(out))
    assert w.returncode == 0, w.stderr
    assert sorted(p.name for p in out.iterdir()) == ["agents-0.json5", "agents-1.json5", "router.yaml"]
    router = out / "router.yaml"  # one line of JSON, which Zenoh reads as YAML, to what the JSON5 gives
    assert str(zenoh.Config.from_file(str(router))) == str(zenoh.Config.from_json5(router.read_text()))
    bad = run("configs", str(EXAMPLE), "--name", "zz", "--out", str(out))
    assert bad.returncode == 2 and "no host named 'zz'" in bad.stderr and "Traceback" not in bad.stderr


def test_systemd_unit_follows_the_guide():
    import configparser

    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read(REPO / "deploy" / "systemd" / "swarmpath-agent@.service")
    exec_start = unit["Service"]["ExecStart"]
    assert "swarmpath agent --id %i --cfg /etc/swarmpath/agent-%i.json5" in exec_start
    assert unit["Service"]["KillSignal"] == "SIGTERM" and unit["Service"]["Restart"] == "on-failure"
    guide = (REPO / "deploy" / "README.md").read_text()
    assert "/etc/swarmpath/agent-17.json5" in guide and "swarmpath-agent@17" in guide
