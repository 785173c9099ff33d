"""The web view's HTTP server (aiohttp), on 127.0.0.1 only.

    GET  /                      the page (static/index.html); it reads the token from its URL
    GET  /static/NAME           its script and style sheet
    GET  /api/state[?frame=N]   the state now -- or, in a replay, at frame N (or at ?t=S seconds)
    GET  /api/timeline          every node's lane so far (a replay: the whole run, and its clock)
    GET  /api/stream            Server-Sent Events: `state` each time it changes, at most
                                about four times a frame; the page does not poll
    POST /api/action            {"verb": "kill", "node": 2}: the CLI verb, its outcome as JSON
                                (cluster/web/control.py: 200 done, 409 refused, 502 failed,
                                400 a wrong request)

Every /api/* request needs the view's token (`Authorization: Bearer TOKEN`
or `?token=TOKEN`): without it the answer is 401 and nothing is looked at
or done.  An action must be a POST of `application/json`, which a page of
another origin cannot send without a preflight that is never granted; a GET
changes nothing.  The stream's states leave out the trails (the page grows
its own from the positions); /api/state carries them.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import os
import secrets
import time
from dataclasses import fields
from pathlib import Path

from aiohttp import web

from cluster.actions import NEEDS_TARGET, TARGET_WORDS
from cluster.web.control import NoSupervisor, answer_status
from cluster.web.replay import NotLive
from rafting.settings import ClusterSettings

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
"""The only address the view listens on."""
DEFAULT_PORT: int = next(f.metadata["const"] for f in fields(ClusterSettings) if f.name == "web")
"""`--web` without a port (rafting/settings.py)."""
STATIC = Path(__file__).with_name("static")
VERBS = ("kill", "pause", "resume", "restart", "transfer", "isolate", "heal", "join", "leave")
"""What the page's buttons (and POST /api/action) can ask: the CLI verbs of the same names."""
KEEPALIVE_S = 15.0


class WebServer:
    """The view of `view` (a LiveView or a ReplayView) served on HOST:port
    (0: any free port), with a fresh token."""

    def __init__(self, view, port: int = DEFAULT_PORT, interval: float = 0.025) -> None:
        self.view = view
        self.port = port
        self.interval = interval
        self.token = secrets.token_urlsafe(24)
        self._runner: web.AppRunner | None = None
        self._hub: asyncio.Task | None = None
        self._queues: set[asyncio.Queue] = set()
        self._wake = asyncio.Event()
        self.looks = 0  # how many times the stream looked at the view (the benchmark's count)

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/?token={self.token}"

    @property
    def addresses(self) -> list:
        """Where it listens: [(host, port)]."""
        return list(self._runner.addresses) if self._runner is not None else []

    async def start(self) -> str:
        app = web.Application(middlewares=[self._auth])
        app.add_routes([
            web.get("/", self._page),
            web.get("/favicon.ico", _no_icon),
            web.static("/static", STATIC),
            web.get("/api/state", self._state),
            web.get("/api/timeline", self._timeline),
            web.get("/api/stream", self._stream),
            web.post("/api/action", self._action),
        ])
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, HOST, self.port, reuse_address=False)
        await site.start()
        self.port = self._runner.addresses[0][1]
        log.info("web view on %s", self.url)
        return self.url

    async def stop(self) -> None:
        if self._hub is not None:
            self._hub.cancel()
        for q in list(self._queues):
            q.put_nowait(None)
        if self._runner is not None:
            await self._runner.cleanup()

    def write_url(self, path: Path) -> None:
        """The URL, token and all, into `path`, readable by its owner only."""
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.fchmod(fd, 0o600)
            os.write(fd, (self.url + "\n").encode())
        finally:
            os.close(fd)

    # --- access -------------------------------------------------------------------------------

    @web.middleware
    async def _auth(self, request: web.Request, handler):
        if request.path.startswith("/api/"):
            given = request.query.get("token", "")
            header = request.headers.get("Authorization", "")
            if header.startswith("Bearer "):
                given = header[len("Bearer "):].strip()
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return web.json_response({"error": "a token is needed: ?token=... or Authorization: Bearer ..."},
                                         status=401, headers={"WWW-Authenticate": "Bearer"})
        response = await handler(request)
        response.headers.setdefault("Cache-Control", "no-store")
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        return response

    # --- the routes ---------------------------------------------------------------------------

    async def _page(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _state(self, request: web.Request) -> web.Response:
        try:
            if self.view.live:
                if "frame" in request.query or "t" in request.query:
                    return _error(400, "a running run has only its present: ?frame= and ?t= are for a replay")
                return web.json_response(await self.view.look())
            frame, t = _number(request, "frame", int), _number(request, "t", float)
            return web.json_response(await self.view.look(frame=frame, t=t))
        except ValueError as exc:
            return _error(400, str(exc))
        except (NoSupervisor, ConnectionError) as exc:
            return _error(503, str(exc))

    async def _timeline(self, request: web.Request) -> web.Response:
        return web.json_response(await self.view.timeline())

    async def _action(self, request: web.Request) -> web.Response:
        if request.content_type != "application/json":
            return _error(415, "an action is a POST of application/json: {\"verb\": ..., \"node\": ...}")
        try:
            body = await request.json()
            action = _action_request(body)
        except (ValueError, TypeError) as exc:
            return _error(400, str(exc))
        began = time.monotonic()
        try:
            answer = await self.view.act(action)
        except NotLive as exc:
            return _error(409, str(exc), made=False)
        except NoSupervisor as exc:
            return _error(503, str(exc), made=False)
        status = answer_status(answer)
        log.info("web: %s -> %d %s", action, status, answer.get("done") or answer.get("error"))
        self._wake.set()
        return web.json_response({"request": action, "status": status, "ok": status == 200,
                                  "took_s": round(time.monotonic() - began, 3), **answer}, status=status)

    async def _stream(self, request: web.Request) -> web.StreamResponse:
        response = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store",
                                               "X-Accel-Buffering": "no"})
        await response.prepare(request)
        queue: asyncio.Queue = asyncio.Queue(maxsize=4)
        self._queues.add(queue)
        if self._hub is None or self._hub.done():
            self._hub = asyncio.ensure_future(self._broadcast())
        try:
            while True:
                try:
                    message = await asyncio.wait_for(queue.get(), KEEPALIVE_S)
                except asyncio.TimeoutError:
                    await response.write(b": keepalive\n\n")
                    continue
                if message is None:
                    break
                await response.write(message)
        except ConnectionError:  # the page went away
            pass
        finally:
            self._queues.discard(queue)
        return response

    async def _broadcast(self) -> None:
        """Look at the view every `interval` (sooner after an action) while
        anyone listens, and send each state that differs from the last."""
        last = None
        while self._queues:
            try:
                state = await self.view.look()
            except (NoSupervisor, ConnectionError) as exc:
                state = {"error": str(exc)}
            except Exception as exc:  # noqa: BLE001 - the stream goes on; the page shows why
                log.exception("web: looking at the view failed")
                state = {"error": f"{type(exc).__name__}: {exc}"}
            self.looks += 1
            state.pop("trails", None)
            changed = {k: v for k, v in state.items() if k != "t"}
            if changed != last:
                last = changed
                data = b"event: state\ndata: " + json.dumps(state).encode() + b"\n\n"
                for q in list(self._queues):
                    if q.full():
                        q.get_nowait()  # a slow page gets the newest, not a backlog
                    q.put_nowait(data)
            if not self.view.live:
                await self._wake.wait()  # a replay does not change
            try:
                await asyncio.wait_for(self._wake.wait(), self.interval)
            except asyncio.TimeoutError:
                pass
            self._wake.clear()


async def _no_icon(request: web.Request) -> web.Response:
    return web.Response(status=204)


def _action_request(body) -> dict:
    """The control request of an action's JSON body; ValueError if it is not one."""
    if not isinstance(body, dict):
        raise ValueError('an action is a JSON object: {"verb": ..., "node": ...}')
    unknown = set(body) - {"verb", "node", "signal", "count"}
    if unknown:
        raise ValueError(f"unknown key(s) {sorted(unknown)}; known: verb, node, signal, count")
    verb, node = body.get("verb"), body.get("node")
    if verb not in VERBS:
        raise ValueError(f"verb must be one of {', '.join(VERBS)}, got {verb!r}")
    request: dict = {"verb": verb}
    if verb in NEEDS_TARGET:
        if node is None:
            raise ValueError(f"{verb} needs a node")
        if not ((isinstance(node, int) and not isinstance(node, bool) and node >= 0) or node in TARGET_WORDS):
            raise ValueError(f"node must be an id or one of {', '.join(TARGET_WORDS)}, got {node!r}")
        request["node"] = node
    elif node is not None:
        raise ValueError(f"{verb} takes no node")
    if verb == "kill":
        request["signal"] = str(body.get("signal", "KILL")).upper()
    if verb == "join":
        request["count"] = body.get("count", 1)
    return request


def _error(status: int, message: str, **extra) -> web.Response:
    return web.json_response({"error": message, "status": status, "ok": False, **extra}, status=status)


def _number(request: web.Request, key: str, kind):
    text = request.query.get(key)
    if text is None:
        return None
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"?{key}= must be a number, got {text!r}") from None
