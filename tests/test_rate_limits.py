"""The routers' rate limits (deploy/hosts/security.py key_rate_limits): one rule per key an agent
process puts, so that a flood of one key is cut without touching another sender's keys."""

from __future__ import annotations

from agent.protocol.keys import Keys
from deploy.hosts.security import KEY_RATE, key_rate_limits
from deploy.launch import credentials

K = Keys("rl")


def test_every_key_an_agent_process_speaks_on_has_its_own_limit_and_nothing_else_has_one() -> None:
    [block] = key_rate_limits([[0], [1, 2, 3], [5, 7]], K)
    assert block["flows"] == ["ingress"] and block["messages"] == ["put"]
    limited = {r["key_expr"] for r in block["rules"]}
    alone = (0, 5, 7)  # 0 in its process, 5 and 7 between gaps: their own keys; 1-3 speak as a batch
    assert limited == {K.state(i) for i in alone} | {K.report(i) for i in alone} | {
        K.batch(1, 3),
        K.report_batch(1, 3),
    }
    assert {r["freq"] for r in block["rules"]} == {KEY_RATE}
    assert key_rate_limits([], K) == []


def test_a_runs_router_config_carries_the_limits_with_or_without_credentials(tmp_path) -> None:
    import json

    creds = credentials.make_credentials(tmp_path / "sec", "rl", [("agents-0", [0, 1, 2])])
    creds.write_configs("tls/127.0.0.1:7447")
    router = json.loads(creds.cfg(credentials.ROUTER).read_text())
    assert router["downsampling"] == key_rate_limits([[0, 1, 2]], K)
    (tmp_path / "ins").mkdir()
    path = credentials.write_rate_limits(tmp_path / "ins", "rl", [[0, 1, 2]])
    assert json.loads(path.read_text()) == {"downsampling": key_rate_limits([[0, 1, 2]], K)}
