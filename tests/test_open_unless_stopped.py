"""agent/zenoh/hub.py open_unless_stopped: a session that dials a router not listening yet opens once it
listens, and a stop meanwhile is heard at once (the service ends instead of dialling on)."""

from __future__ import annotations

import asyncio
import time

import pytest
import zenoh

from agent.zenoh.config import dialling_flags, make_config
from agent.zenoh.hub import open_unless_stopped
from deploy.launch.supervisor import free_port


@pytest.mark.zenoh
def test_a_dialling_open_waits_for_its_router_and_a_stop_ends_the_wait():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = make_config("client", connect=[endpoint], cfg_set=dialling_flags())

    async def stopped_while_dialling() -> tuple[object, float]:
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(0.3, stop.set)
        t0 = time.monotonic()
        return await open_unless_stopped(conf, stop), time.monotonic() - t0

    session, waited = asyncio.run(stopped_while_dialling())
    assert session is None and waited < 5.0  # not the dial's 60 s

    async def opened_once_the_router_listens() -> bool:
        stop = asyncio.Event()
        opening = asyncio.ensure_future(open_unless_stopped(conf, stop))
        await asyncio.sleep(0.3)
        assert not opening.done()  # dialling: nobody listens yet
        with zenoh.open(make_config("router", listen=[endpoint])):
            async with asyncio.timeout(30):
                session = await opening
            assert session is not None
            session.close()
        return True

    assert asyncio.run(opened_once_the_router_listens())
