"""The web view's server on its own (cluster/web/server.py), over a stand-in
view that records what it is asked: the token guards every /api/* and an
unauthorized request does nothing; actions are POSTs of JSON only; a GET
changes nothing; the server listens on 127.0.0.1 and nowhere else."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import stat

import aiohttp
import pytest

from cluster.ports import free_base_port
from cluster.web.server import HOST, WebServer, _action_request

ENDPOINTS = [("GET", "/api/state"), ("GET", "/api/timeline"), ("GET", "/api/stream"), ("POST", "/api/action")]


class StandIn:
    """A live view whose state counts its looks and whose actions are recorded."""

    live = True

    def __init__(self) -> None:
        self.acted: list[dict] = []
        self.frame = 0

    async def look(self) -> dict:
        self.frame += 1
        return {"live": True, "t": 0.0, "frame": self.frame, "term": 1, "leader": 0, "nodes": [], "positions": [],
                "trails": {}, "events": []}

    async def timeline(self) -> dict:
        return {"live": True, "lanes": {}}

    async def act(self, request: dict) -> dict:
        self.acted.append(request)
        if request.get("node") == 9:
            return {"error": "node 9 is not running", "made": False}
        return {"done": f"did {request['verb']}"}


def serve(check):
    """Run `check(server, session, base)` against a server of a StandIn."""
    async def main():
        server = WebServer(StandIn(), port=free_base_port(HOST, 1))
        await server.start()
        try:
            async with aiohttp.ClientSession() as session:
                return await check(server, session, f"http://{HOST}:{server.port}")
        finally:
            await server.stop()
    return asyncio.run(main())


def test_every_api_endpoint_answers_401_without_the_right_token_and_does_nothing():
    async def check(server, session, base):
        statuses = []
        for method, path in ENDPOINTS:
            for headers, query in (({}, ""), ({}, "?token=wrong"), ({"Authorization": "Bearer wrong"}, ""),
                                   ({"Authorization": "Basic " + server.token}, "")):
                async with session.request(method, base + path + query, headers=headers,
                                           json={"verb": "kill", "node": 1}) as r:
                    statuses.append((method, path, query, r.status))
        return statuses, server.view.acted, server.view.frame

    statuses, acted, looks = serve(check)
    assert {s for *_, s in statuses} == {401}, statuses
    assert acted == [] and looks == 0  # nothing done, nothing even looked at


def test_the_token_is_accepted_as_bearer_or_query_and_a_get_changes_nothing():
    async def check(server, session, base):
        async with session.get(base + "/api/state", headers={"Authorization": f"Bearer {server.token}"}) as r:
            first = (r.status, await r.json())
        async with session.get(base + f"/api/state?token={server.token}") as r:
            second = r.status
        async with session.get(base + f"/api/action?token={server.token}") as r:  # an action is never a GET
            get_action = r.status
        return first, second, get_action, server.view.acted

    (status, body), second, get_action, acted = serve(check)
    assert status == 200 and body["frame"] == 1 and second == 200
    assert get_action == 405 and acted == []


def test_an_action_is_a_post_of_json_with_the_verbs_outcome():
    async def check(server, session, base):
        auth = {"Authorization": f"Bearer {server.token}"}
        out = {}
        async with session.post(base + "/api/action", headers=auth | {"Content-Type": "text/plain"},
                                data=json.dumps({"verb": "kill", "node": 1})) as r:  # a form-like post: refused
            out["text/plain"] = r.status
        for name, body in (("done", {"verb": "kill", "node": 1}), ("refused", {"verb": "kill", "node": 9}),
                           ("unknown verb", {"verb": "explode", "node": 1}), ("no node", {"verb": "pause"}),
                           ("heal takes none", {"verb": "heal", "node": 1}), ("bool node", {"verb": "kill", "node": True}),
                           ("heal", {"verb": "heal"})):
            async with session.post(base + "/api/action", headers=auth, json=body) as r:
                out[name] = (r.status, await r.json())
        return out, server.view.acted

    out, acted = serve(check)
    assert out["text/plain"] == 415
    assert out["done"][0] == 200 and out["done"][1]["done"] == "did kill" and out["done"][1]["ok"] is True
    assert out["refused"][0] == 409 and out["refused"][1]["made"] is False
    for bad in ("unknown verb", "no node", "heal takes none", "bool node"):
        assert out[bad][0] == 400, (bad, out[bad])
    assert out["heal"][0] == 200
    # Only the well-formed requests reached the view -- as the CLI sends them.
    assert acted == [{"verb": "kill", "node": 1, "signal": "KILL"}, {"verb": "kill", "node": 9, "signal": "KILL"},
                     {"verb": "heal"}]


def test_the_stream_sends_states_as_server_sent_events():
    async def check(server, session, base):
        async with session.get(base + f"/api/stream?token={server.token}") as r:
            kind = r.headers["Content-Type"]
            events = []
            while len(events) < 3:
                line = (await r.content.readline()).decode()
                if line.startswith("data: "):
                    events.append(json.loads(line[6:]))
        return kind, events

    kind, events = serve(check)
    assert kind.startswith("text/event-stream")
    frames = [e["frame"] for e in events]
    assert frames == sorted(frames) and len(set(frames)) == 3  # each a new state
    assert all("trails" not in e for e in events)


def test_it_listens_on_127_0_0_1_only_and_the_url_file_is_private(tmp_path):
    async def check(server, session, base):
        path = tmp_path / "web.url"
        server.write_url(path)
        reachable = {}
        for host in ("127.0.0.1", "127.0.0.2", "127.1.2.3"):  # loopback only, in tests
            with socket.socket() as s:
                s.settimeout(1.0)
                reachable[host] = s.connect_ex((host, server.port)) == 0
        return server.addresses, path.read_text(), stat.S_IMODE(os.stat(path).st_mode), server, reachable

    addresses, text, mode, server, reachable = serve(check)
    assert [a[0] for a in addresses] == ["127.0.0.1"]
    assert reachable.pop("127.0.0.1") is True
    assert not any(reachable.values()), reachable
    assert text.strip() == f"http://127.0.0.1:{server.port}/?token={server.token}" and mode == 0o600
    assert len(server.token) >= 32


def test_each_view_draws_its_own_token():
    assert WebServer(StandIn()).token != WebServer(StandIn()).token


@pytest.mark.parametrize("body, error", [
    ([1], "a JSON object"), ({"verb": "kill", "node": 1, "x": 1}, "unknown key"),
    ({"verb": "kill", "node": -1}, "node must be"), ({"verb": "kill", "node": "everyone"}, "node must be"),
])
def test_a_malformed_action_is_refused_with_its_reason(body, error):
    with pytest.raises(ValueError, match=error):
        _action_request(body)
