"""Admission of connections that have not authenticated (rafting/net/listener.py):
bounded per source address and in all, kept within the descriptors left
after storage's reserve, and shed -- never fatal -- when accept() runs out
of descriptors."""

import asyncio
import dataclasses
import errno
import socket

import pytest

from rafting.net import admin_request

from net_helpers import CLUSTER, FAST, HOST, TOKEN, eventually, run, transport

pytestmark = pytest.mark.timeout(30)


async def _idle(addr, n: int, source: str = HOST) -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind((source, 0))
        s.setblocking(False)
        s.connect_ex(addr)
        socks.append(s)
    return socks


async def _admin(addr) -> dict:
    return await admin_request(addr, CLUSTER, TOKEN, {"op": "status"}, timeout=3.0)


def test_strangers_from_one_source_past_the_bound_are_closed_and_others_still_get_in():
    async def go():
        cfg = dataclasses.replace(FAST, max_unauthenticated_per_host=4, handshake_timeout=5.0)
        t = await transport(1, config=cfg, on_admin=lambda r: {"ok": True})
        flood = await _idle(t.address, 12, source="127.0.0.2")
        try:
            await eventually(lambda: t.stats()["shed_per_source"] == 8, what="8 shed")
            assert t.stats()["unauthenticated"] == 4
            assert await _admin(t.address) == {"ok": True}  # another source address is not held up
        finally:
            for s in flood:
                s.close()
            await t.close()
    run(go())


def test_past_the_total_bound_the_node_stops_accepting_until_a_stranger_leaves():
    async def go():
        cfg = dataclasses.replace(FAST, max_unauthenticated=3, handshake_timeout=0.3)
        t = await transport(1, config=cfg, on_admin=lambda r: {"ok": True})
        flood = await _idle(t.address, 6, source="127.0.0.3")
        try:
            await eventually(lambda: t.stats()["accepted"] >= 3, what="3 accepted")
            await asyncio.sleep(0.1)
            assert t.stats()["unauthenticated"] <= 3
            # The deadline frees the slots; a good client waiting in the backlog gets in.
            assert await _admin(t.address) == {"ok": True}
            assert t.stats()["timed_out"] >= 3
        finally:
            for s in flood:
                s.close()
            await t.close()
    run(go())


def test_emfile_on_accept_sheds_the_oldest_strangers_and_the_node_goes_on(monkeypatch):
    async def go():
        cfg = dataclasses.replace(FAST, handshake_timeout=10.0, shed_batch=2)
        t = await transport(1, config=cfg, on_admin=lambda r: {"ok": True})
        flood = await _idle(t.address, 3, source="127.0.0.4")
        await eventually(lambda: t.stats()["unauthenticated"] == 3, what="3 strangers waiting")
        loop = asyncio.get_running_loop()
        real, failures = loop.sock_accept, [OSError(errno.EMFILE, "Too many open files")]

        async def accept(sock):
            if failures:
                raise failures.pop()
            return await real(sock)
        monkeypatch.setattr(loop, "sock_accept", accept)
        try:
            late = await _idle(t.address, 1, source="127.0.0.5")  # wakes the loop, which then fails once
            await eventually(lambda: t.stats()["out_of_resources"] == 1, what="the EMFILE")
            await eventually(lambda: t.stats()["shed_for_room"] == 2, what="two oldest shed")
            assert await _admin(t.address) == {"ok": True}
        finally:
            for s in flood + late:
                s.close()
            await t.close()
    run(go())
