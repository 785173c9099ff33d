"""The Dialer paces the dials to learners (NetSettings.dials_in_flight at
once) and never makes a voter's link wait behind them
(rafting/net/peer_link.py)."""

from __future__ import annotations

import asyncio

from rafting.net import peer_link
from rafting.net.peer_link import Dialer
from rafting.net.settings import NetSettings


def test_learner_dials_wait_their_turn_and_a_voters_dial_does_not(monkeypatch):
    release = asyncio.Event()
    under_way: set[int] = set()
    most = 0

    async def fake_dial(addr, *, expect_node, **_):
        nonlocal most
        under_way.add(expect_node)
        most = max(most, len({p for p in under_way if p != 99}))
        if expect_node != 99:
            await release.wait()
        under_way.discard(expect_node)
        return object(), expect_node

    monkeypatch.setattr(peer_link, "dial", fake_dial)

    async def main():
        dialer = Dialer(0, "c", b"token", NetSettings(dials_in_flight=2))
        learners = [asyncio.create_task(dialer.dial(p, ("127.0.0.1", 1))) for p in range(1, 6)]
        await asyncio.sleep(0.01)
        assert len(under_way) == 2  # two learners' dials under way, three waiting
        voter = await asyncio.wait_for(dialer.dial(99, ("127.0.0.1", 1), paced=False), 1.0)
        assert voter is not None and dialer.connects == 1
        release.set()
        await asyncio.gather(*learners)
        assert (dialer.dials, dialer.connects, most) == (6, 6, 2)

    asyncio.run(main())
