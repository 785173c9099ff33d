"""The admin RPC: an authenticated client sends maps and gets one map back
for each, from the node's on_admin callback."""

import asyncio
import logging
import threading

import pytest

from rafting.net import AdminClient, AdminError, admin_request, admin_request_sync
from rafting.net.connection import dial

from net_helpers import CLUSTER, HOST, TOKEN, run, transport

pytestmark = pytest.mark.timeout(30)


async def on_admin(request):
    if request.get("op") == "fail":
        raise RuntimeError("no such thing")
    if request.get("op") == "bad-response":
        return {"value": object()}
    return {"ok": True, "echo": request}


def test_request_response():
    async def go():
        b = await transport(2, on_admin=on_admin)
        assert await admin_request(b.address, CLUSTER, TOKEN, {"op": "status"}) == \
            {"ok": True, "echo": {"op": "status"}}
        await b.close()
    run(go())


def test_a_kept_open_client_gets_one_response_per_request_in_order():
    async def go():
        b = await transport(2, on_admin=lambda req: {"n": req["n"] * 2})  # sync handler too
        async with AdminClient(b.address, CLUSTER, TOKEN) as c:
            assert [await c.request({"n": i}) for i in range(20)] == [{"n": 2 * i} for i in range(20)]
        await b.close()
    run(go())


def test_handler_failure_is_answered_and_the_connection_survives(caplog):
    async def go():
        b = await transport(2, on_admin=on_admin)
        async with AdminClient(b.address, CLUSTER, TOKEN) as c:
            assert (await c.request({"op": "fail"}))["error"] == "RuntimeError: no such thing"
            assert "error" in await c.request({"op": "bad-response"})
            assert (await c.request({"op": "x"}))["ok"] is True
        await b.close()
    with caplog.at_level(logging.ERROR):
        run(go())


@pytest.mark.parametrize("kw, words", [
    ({"token": "wrong"}, "wrong cluster token"),
    ({"cluster_id": "elsewhere"}, "wrong cluster id"),
])
def test_misconfigured_admin_client_gets_a_clear_error(kw, words):
    async def go():
        b = await transport(2, on_admin=on_admin)
        args = {"cluster_id": CLUSTER, "token": TOKEN, **kw}
        with pytest.raises(AdminError, match=words):
            await admin_request(b.address, args["cluster_id"], args["token"], {"op": "status"})
        await b.close()
    run(go())


def test_node_without_admin_handler_refuses_admin_clients():
    async def go():
        b = await transport(2)
        with pytest.raises(AdminError, match="admin connections are not served"):
            await admin_request(b.address, CLUSTER, TOKEN, {})
        await b.close()
    run(go())


def test_unreachable_node_is_an_admin_error():
    import socket
    with socket.socket() as s:
        s.bind((HOST, 0))
        port = s.getsockname()[1]
    with pytest.raises(AdminError, match="unreachable"):
        run(admin_request((HOST, port), CLUSTER, TOKEN, {}, timeout=1.0))


def test_non_map_request_closes_the_connection(caplog):
    async def go():
        b = await transport(2, on_admin=on_admin)
        conn, _ = await dial(b.address, cluster_id=CLUSTER, token=TOKEN, role="admin", node_id=None)
        conn.write_frame(b"\x93\x01\x02\x03")  # an array
        assert await asyncio.wait_for(conn.read_frame(), 5) is None
        conn.abort()
        await b.close()
    with caplog.at_level(logging.WARNING):
        run(go())
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(lines) == 1 and lines[0].startswith("closed connection from admin client at 127.0.0.1:")
    assert "malformed admin request" in lines[0]


def test_sync_wrapper_for_command_line_tools():
    loop = asyncio.new_event_loop()
    ready = threading.Event()
    box = {}

    async def serve():
        box["t"] = await transport(2, on_admin=on_admin)
        box["stop"] = asyncio.Event()
        ready.set()
        await box["stop"].wait()
        await box["t"].close()

    thread = threading.Thread(target=lambda: loop.run_until_complete(serve()))
    thread.start()
    try:
        assert ready.wait(5)
        assert admin_request_sync(box["t"].address, CLUSTER, TOKEN, {"op": "ping"})["ok"] is True
    finally:
        loop.call_soon_threadsafe(lambda: box["stop"].set())
        thread.join(5)
        loop.close()


class _Batch:
    """A connection stand-in holding requests that arrived together."""

    def __init__(self, requests, log):
        from rafting.net.packing import pack_map
        self._frames = [pack_map(r) for r in requests]
        self.log = log
        self.peer = "test"

    @property
    def frames_ready(self):
        return bool(self._frames)

    async def read_frame(self):
        return self._frames.pop(0) if self._frames else None

    def write_frames(self, payloads):
        from rafting.net.packing import unpack_map
        self.log.append([unpack_map(p, ValueError, "answer")["n"] for p in payloads])

    async def drain(self):
        pass


def test_answers_to_requests_that_arrived_together_go_out_in_one_write():
    from rafting.net.admin import serve_admin
    writes = []
    asyncio.run(serve_admin(_Batch([{"n": 1}, {"n": 2}, {"n": 3}], writes), lambda r: {"n": r["n"]}))
    assert writes == [[1, 2, 3]]


def test_answers_given_before_a_waiting_request_are_sent_before_it_waits():
    from rafting.net.admin import serve_admin
    writes = []

    def on_admin(request):
        if request["n"] != 2:
            return {"n": request["n"]}

        async def wait():
            assert writes == [[1]], "the answer to request 1 waited for request 2"
            return {"n": 2}
        return wait()

    asyncio.run(serve_admin(_Batch([{"n": 1}, {"n": 2}, {"n": 3}], writes), on_admin))
    assert writes == [[1], [2, 3]]
