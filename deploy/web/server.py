"""The view's web server (aiohttp): the page, its WebSocket and a small JSON API, over a feed.

A feed is live.LiveSwarm (a running swarm) or replay.Replay (a recorded run). The server knows no
swarm: it serves the page's two static files, hands each WebSocket client the feed's opening
messages, pushes what the feed publishes to every client, passes a client's messages (a replay's
seek) to the feed, and the page's controls (POST /api/control) to the feed's `control`.

Bound to 127.0.0.1 unless told otherwise. Every request but the two static files carries the token
printed in the URL (`?token=`, or the header X-Swarmpath-Token): another local user, or a web page
in the same browser, reaches neither the swarm's controls nor its state without it. And a web page
cannot borrow a browser that holds the token: every request must name the view by an address it is
reached at (its Host: an IP literal, localhost or the bound host, so a DNS name rebound to 127.0.0.1
is refused), a request that says where it comes from (Origin, as browsers do on POSTs and WebSockets)
must come from the page itself, and a control is application/json, which no cross-origin form or
plain fetch can send without asking first. The page keeps the token out of its address bar once read.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import secrets
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from deploy.web.scene import Scene

STATIC = Path(__file__).parent / "static"
TOKEN_HEADER = "X-Swarmpath-Token"
MAX_CONTROL_BYTES = 4096


class ControlError(Exception):
    """A control the feed refuses (bad arguments, or the swarm said no): the page shows the text."""


class Feed(Protocol):
    mode: str  # "live" or "replay"

    def scene_for(self, client: dict[str, Any]) -> Scene:
        """The scene a client sees (a replay keeps one per client: each seeks on its own)."""
        ...

    def opening(self, client: dict[str, Any]) -> list[dict[str, Any]]:
        """The messages a new client gets first: hello, the world, a full update."""
        ...

    def on_message(self, client: dict[str, Any], msg: dict[str, Any]) -> list[dict[str, Any]]:
        """The answer to one message of a client (a replay's {"seek": k})."""
        ...

    async def control(self, cmd: dict[str, Any]) -> str:
        """Carry out one control of the page; what it did, in one line; ControlError if refused."""
        ...


class ViewServer:
    def __init__(self, feed: Feed, host: str = "127.0.0.1", port: int = 0) -> None:
        self.feed = feed
        self.host, self.port = host, port
        self.token = secrets.token_urlsafe(16)
        self.clients: dict[web.WebSocketResponse, dict[str, Any]] = {}
        self.sent = 0  # messages pushed, all clients together (statistics())
        app = web.Application(client_max_size=MAX_CONTROL_BYTES, middlewares=[self._guard])
        app.add_routes(
            [
                web.get("/", self._page),
                web.get("/view.js", self._script),
                web.get("/ws", self._ws),
                web.get("/api/status", self._status),
                web.get("/api/world", self._world),
                web.get("/api/robot/{rid}", self._robot),
                web.post("/api/control", self._control),
            ]
        )
        self._runner = web.AppRunner(app, access_log=None)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/?token={self.token}"

    async def start(self) -> None:
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = site._server  # aiohttp offers no public way to learn the port it bound for port 0
        assert isinstance(server, asyncio.Server)
        self.port = server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        for ws in list(self.clients):
            await ws.close()
        await self._runner.cleanup()

    async def publish(self, messages: list[dict[str, Any]]) -> None:
        """Push messages to every client; a client that went away is dropped."""
        if not messages or not self.clients:
            return
        texts = [json.dumps(m, separators=(",", ":")) for m in messages]
        for ws in list(self.clients):
            try:
                for text in texts:
                    await ws.send_str(text)
                    self.sent += 1
            except (ConnectionError, RuntimeError):
                self.clients.pop(ws, None)

    def statistics(self) -> dict[str, int]:
        return {"clients": len(self.clients), "sent": self.sent}

    # --- handlers -------------------------------------------------------------------------------------

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        """Refuse what another origin, or a rebound DNS name, sends through a browser (the module's
        docstring)."""
        if not self._reached_by(request.host):
            raise web.HTTPForbidden(text=f"the view is not {request.host!r}: use the URL it printed")
        origin = request.headers.get("Origin")
        if origin is not None and origin != f"{request.scheme}://{request.host}":
            raise web.HTTPForbidden(text="a request from another page than the view's")
        return await handler(request)

    def _reached_by(self, host: str) -> bool:
        """Is `host` (a Host header) an address of this server: an IP literal, localhost or its own?"""
        if host.startswith("["):  # [v6 literal]:port
            name = host[1:].partition("]")[0]
        elif host.count(":") == 1:  # name:port
            name = host.partition(":")[0]
        else:  # a name without a port, or a bare v6 literal
            name = host
        if name in ("localhost", self.host):
            return True
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return False
        return True

    def _check(self, request: web.Request) -> None:
        given = request.query.get("token") or request.headers.get(TOKEN_HEADER) or ""
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            raise web.HTTPForbidden(text="the view's token is missing or wrong: use the URL it printed")

    async def _page(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def _script(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "view.js", headers={"Cache-Control": "no-store"})

    async def _status(self, request: web.Request) -> web.Response:
        self._check(request)
        return web.json_response({"mode": self.feed.mode, **self.feed.scene_for({}).status()})

    async def _world(self, request: web.Request) -> web.Response:
        self._check(request)
        return web.json_response(self.feed.scene_for({}).world_message())

    async def _robot(self, request: web.Request) -> web.Response:
        self._check(request)
        try:
            rid = int(request.match_info["rid"])
        except ValueError:
            raise web.HTTPBadRequest(text="a robot id is a number") from None
        client = self._client_of(request.query.get("client"))
        detail = self.feed.scene_for(client).robot(rid)
        if detail is None:
            raise web.HTTPNotFound(text=f"no robot {rid} in the world")
        return web.json_response(detail)

    def _client_of(self, name: str | None) -> dict[str, Any]:
        for state in self.clients.values():
            if name is not None and state.get("name") == name:
                return state
        return {}

    async def _control(self, request: web.Request) -> web.Response:
        self._check(request)
        if request.content_type != "application/json":
            raise web.HTTPUnsupportedMediaType(text="a control is a JSON object sent as application/json")
        try:
            cmd = await request.json()
        except ValueError:
            raise web.HTTPBadRequest(text="a control is a JSON object") from None
        if not isinstance(cmd, dict):
            raise web.HTTPBadRequest(text="a control is a JSON object")
        try:
            text = await self.feed.control(cmd)
        except ControlError as exc:
            return web.json_response({"ok": False, "error": str(exc)}, status=400)
        return web.json_response({"ok": True, "text": text})

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        self._check(request)
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        client: dict[str, Any] = {"name": request.query.get("client", "")}
        for m in self.feed.opening(client):
            await ws.send_str(json.dumps(m, separators=(",", ":")))
        self.clients[ws] = client
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                with contextlib.suppress(ValueError):
                    data = json.loads(msg.data)
                    if isinstance(data, dict):
                        for m in self.feed.on_message(client, data):
                            await ws.send_str(json.dumps(m, separators=(",", ":")))
        finally:
            self.clients.pop(ws, None)
        return ws


@contextlib.asynccontextmanager
async def open_server(feed: Feed, host: str = "127.0.0.1", port: int = 0) -> AsyncIterator[ViewServer]:
    server = ViewServer(feed, host, port)
    await server.start()
    try:
        yield server
    finally:
        await server.close()
