"""The client side of the world service's protocol, for observers and tools (never for agents).

One way to ask the world anything: wait for its liveliness token (declared once every queryable is
up, docs/protocol.md), then query a key and decode the msgpack map it answers. A world that refuses
(an error reply) raises WorldRefused with its message; a world that does not answer raises TimeoutError.
"""

from __future__ import annotations

import asyncio
from typing import Any

from agent.protocol.keys import Keys
from agent.protocol.messages import VERSION, MessageError, pack, unpack_map
from agent.zenoh.hub import Hub

UNREACHED_PAUSE = 0.2  # [s] before asking again a query that reached nobody


class WorldRefused(RuntimeError):
    """The world service answered with an error reply (its message is the exception's)."""


async def wait_world(hub: Hub, keys: Keys, timeout: float) -> None:
    """Until the world service of this swarm is up; TimeoutError after `timeout` seconds [s]."""
    try:
        async with asyncio.timeout(timeout):
            await hub.wait_token(keys.world_alive)
    except TimeoutError:
        raise TimeoutError(
            f"no world service on {keys.world_alive} after {timeout:g} s (is it running?)"
        ) from None


async def ask(
    hub: Hub,
    key: str,
    what: str,
    payload: bytes | None = None,
    *,
    timeout: float = 10.0,
    attempts: int = 3,
) -> dict[str, Any]:
    """The world's answer on `key`, a map; `what` names it in error messages. A query that gets no
    answer in `timeout` seconds [s] is asked again, `attempts` times in all: a world busy serving a
    few hundred robots at start-up can be slower than one query's timeout. A query that reached
    nobody (it ends at once without a reply: the world's token can be routed before its queryables)
    is asked again after a pause, within the same attempts x timeout, unless `attempts` is 1."""
    loop = asyncio.get_running_loop()
    end = loop.time() + attempts * timeout
    timed_out = 0
    while True:
        replies = await hub.get(key, payload, timeout=timeout)
        for _key, ok, data in replies:
            if ok:
                return unpack_map(data, what)
            try:
                refusal = unpack_map(data, what)
            except MessageError:
                continue  # not the world's: Zenoh's own error reply (the query timed out)
            raise WorldRefused(f"{what}: {refusal.get('error', 'error reply')}")
        timed_out += bool(replies)
        if timed_out >= attempts or attempts == 1 or loop.time() + UNREACHED_PAUSE >= end:
            break
        if not replies:
            await asyncio.sleep(UNREACHED_PAUSE)
    raise TimeoutError(
        f"no answer on {key} after {attempts} queries of {timeout:g} s (is the world service running?)"
        if timed_out >= attempts
        else f"no answer on {key} within {attempts * timeout:g} s (is the world service running?)"
    )


async def truth(hub: Hub, keys: Keys, *, timeout: float = 10.0) -> dict[str, Any]:
    """The world's ground truth (world/truth): its scenario, the changes since, the versions."""
    return await ask(hub, keys.truth, "truth", timeout=timeout)


async def admin(
    hub: Hub, keys: Keys, op: str, args: dict[str, Any], *, timeout: float = 10.0
) -> dict[str, Any]:
    """One world/admin/<op> request (start, door, add, remove) and the world's answer. Asked once: an
    add whose answer was lost must not add a second robot."""
    return await ask(hub, keys.admin(op), op, pack({"v": VERSION, **args}), timeout=timeout, attempts=1)
