"""Helpers shared by the tests of rafting.net (not a test module)."""

from __future__ import annotations

import asyncio
import time
from typing import Awaitable, Callable

from rafting.net import NetSettings, Transport

HOST = "127.0.0.1"
CLUSTER = "test-cluster"
TOKEN = "s3cret-token"
# Fast retries after a refusal keep the tests short.
FAST = NetSettings(refused_backoff=0.05, handshake_timeout=1.0, connect_timeout=1.0)


def run(coro: Awaitable, timeout: float = 15.0):
    """asyncio.run with a time bound, failing on anything the loop would
    only have logged (an exception in a callback, a task never awaited)."""
    errors: list[dict] = []

    async def bounded():
        asyncio.get_running_loop().set_exception_handler(lambda loop, ctx: errors.append(ctx))
        return await asyncio.wait_for(coro, timeout)
    result = asyncio.run(bounded())
    assert not errors, errors
    return result


async def eventually(pred: Callable[[], bool], timeout: float = 5.0, what: str = "condition") -> None:
    """Poll `pred` until true (functional waiting, no timing assertion)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.002)


class Inbox:
    def __init__(self) -> None:
        self.got: list[tuple[int, bytes]] = []

    def __call__(self, sender: int, payload: bytes) -> None:
        self.got.append((sender, payload))

    def payloads(self, sender: int | None = None) -> list[bytes]:
        return [p for s, p in self.got if sender is None or s == sender]


async def transport(node_id: int, peers=None, *, token=TOKEN, cluster=CLUSTER, port=0,
                    on_message=None, on_admin=None, on_peer_down=None, config=FAST, links=None) -> Transport:
    t = Transport(node_id, (HOST, port), peers or {}, cluster, token,
                  on_message if on_message is not None else Inbox(),
                  on_admin=on_admin, on_peer_down=on_peer_down, config=config, links=links)
    await t.start()
    return t


async def close_all(*ts: Transport) -> None:
    for t in ts:
        await t.close()


def link(*ts: Transport) -> None:
    """Make every transport a peer of every other."""
    for a in ts:
        for b in ts:
            if a is not b:
                a.add_peer(b.node_id, b.address)


async def send_until(t: Transport, peer: int, inbox: Inbox, payload: bytes, timeout: float = 5.0) -> None:
    """Resend `payload` until it is delivered: messages sent while a link is
    (re)connecting may be legitimately lost."""
    deadline = time.monotonic() + timeout
    while payload not in inbox.payloads():
        if time.monotonic() > deadline:
            raise AssertionError(f"{payload!r} never delivered to node {peer}")
        t.send(peer, payload)
        await asyncio.sleep(0.005)
