"""The world client's reading of answers: the world's refusal, Zenoh's own error replies, silence."""

from __future__ import annotations

import pytest

from agent.protocol.keys import Keys
from agent.protocol.messages import pack
from sim_world.world_client import WorldRefused, admin, ask


class FakeHub:
    """Hub.get answering from a script of reply lists, one list per query."""

    def __init__(self, *answers: list[tuple[str, bool, bytes]]) -> None:
        self.answers = list(answers)
        self.asked: list[str] = []

    async def get(self, key: str, payload: bytes | None = None, *, timeout: float = 5.0):
        self.asked.append(key)
        return self.answers.pop(0) if self.answers else []


TRUTH = pack({"v": 1, "version": 3})


async def test_a_zenoh_timeout_reply_is_not_a_refusal_and_the_query_is_asked_again():
    hub = FakeHub([("", False, b"Timeout")], [("k", True, TRUTH)])
    assert (await ask(hub, "k", "truth"))["version"] == 3
    assert hub.asked == ["k", "k"]


async def test_the_worlds_refusal_is_raised_with_its_message():
    hub = FakeHub([("", False, pack({"v": 1, "error": "no door named 'x'"}))])
    with pytest.raises(WorldRefused, match="door: no door named 'x'"):
        await ask(hub, "k", "door")


async def test_silence_gives_up_after_the_attempts():
    timeout = ("", False, b"Timeout")
    hub = FakeHub([timeout], [timeout], [timeout], [("k", True, TRUTH)])
    with pytest.raises(TimeoutError, match="after 3 queries"):
        await ask(hub, "k", "truth", timeout=0.1)
    assert len(hub.asked) == 3


async def test_a_query_that_reached_nobody_is_asked_again_after_a_pause_within_the_time():
    hub = FakeHub([], [], [], [], [("k", True, TRUTH)])  # the world's queryable not routed yet
    assert (await ask(hub, "k", "truth", timeout=1.0))["version"] == 3
    assert len(hub.asked) == 5
    hub = FakeHub()  # nobody, ever
    with pytest.raises(TimeoutError, match="within 0.9 s"):
        await ask(hub, "k", "truth", timeout=0.3)
    assert 2 <= len(hub.asked) <= 5


async def test_an_admin_request_is_asked_once():
    hub = FakeHub()
    with pytest.raises(TimeoutError):
        await admin(hub, Keys("s"), "add", {"x": 1.0, "y": 1.0, "heading": 0.0})
    assert hub.asked == ["swarmpath/s/world/admin/add"]
