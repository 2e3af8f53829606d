"""What make_config() writes into a Zenoh config (no session is opened here)."""

from __future__ import annotations

import json

from agent.zenoh.config import make_config


def _delay(conf) -> object:
    return json.loads(conf.get_json("scouting/delay"))


def test_a_router_that_dials_no_router_opens_without_the_scouting_delay(tmp_path):
    assert _delay(make_config("router", listen=["tcp/127.0.0.1:7447"])) == 0
    # one that dials others keeps Zenoh's: its open waits for those links
    assert _delay(make_config("router", listen=["tcp/127.0.0.1:7447"], connect=["tcp/10.0.0.2:7447"])) is None
    assert _delay(make_config("client", connect=["tcp/127.0.0.1:7447"])) is None
    cfg = tmp_path / "router.json5"
    cfg.write_text(json.dumps({"mode": "router", "scouting": {"delay": 250}}))
    assert _delay(make_config("router", cfg_file=str(cfg))) == 250  # the file's own value stays
    dialing = tmp_path / "dialing.json5"
    dialing.write_text(json.dumps({"mode": "router", "connect": {"endpoints": ["tcp/10.0.0.2:7447"]}}))
    assert _delay(make_config("router", cfg_file=str(dialing))) is None


def test_a_dialling_client_waits_for_its_router_and_one_that_does_not_fails_at_once():
    from agent.zenoh.config import DIAL_TIMEOUT_MS, dialling_flags

    dialling = make_config("client", connect=["tcp/127.0.0.1:7447"], cfg_set=dialling_flags())
    assert json.loads(dialling.get_json("connect/timeout_ms")) == DIAL_TIMEOUT_MS
    assert json.loads(dialling.get_json("connect/retry"))["period_max_ms"] <= 100
    plain = make_config("client", connect=["tcp/127.0.0.1:7447"])
    assert json.loads(plain.get_json("connect/timeout_ms")) is None
