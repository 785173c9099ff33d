"""Links like a swarm's radio (rafting/net/link_model.py, issue 21): a
message is dropped at its sender when the peer is out of range or the draw
says lost, held back by delay ± jitter otherwise; dropped messages are
never written, held ones may overtake each other, and the admin RPC is not
shaped.  Two real transports on loopback, one link model at the sender."""

import asyncio
import tomllib

import pytest

from rafting.net import admin_request
from rafting.net.link_model import LinkModel, LinkSettings
from rafting.settings import Settings, SettingsError

from net_helpers import CLUSTER, TOKEN, Inbox, eventually, link, run, send_until, transport

pytestmark = pytest.mark.timeout(30)


async def pair(model: LinkModel):
    """Node 1 (shaped by `model`, unshaped until the test sets it) and node 2, connected."""
    shaping = model.settings
    model.set(LinkSettings())
    inbox = Inbox()
    a = await transport(1, links=model)
    b = await transport(2, on_message=inbox)
    link(a, b)
    await send_until(a, 2, inbox, b"hello")
    inbox.got.clear()
    model.set(shaping)
    return a, b, inbox


def test_a_lost_message_is_never_sent_and_is_counted():
    async def go():
        model = LinkModel(1, LinkSettings(loss=1.0))
        a, b, inbox = await pair(model)
        for i in range(50):
            assert not a.send(2, b"lost %d" % i)
        model.set(LinkSettings())
        await send_until(a, 2, inbox, b"after")
        assert inbox.payloads() == [b"after"] * len(inbox.payloads())  # none of the 50 arrived, late or not
        assert model.stats[2].lost == 50
        assert a.stats()["peers"][2]["sent"] < 50  # never written to the socket
        await a.close(), await b.close()
    run(go())


def test_loss_drops_about_its_share_from_a_seeded_draw():
    async def go():
        model = LinkModel(1, LinkSettings(loss=0.3, link_seed=7))
        a, b, inbox = await pair(model)
        sent = [a.send(2, b"%d" % i) for i in range(400)]
        await eventually(lambda: len(inbox.got) == sum(sent), what="every message not lost")
        assert 80 <= model.stats[2].lost <= 160  # 120 expected of 400
        assert [p for p, ok in zip(range(400), sent) if ok] == [int(p) for p in inbox.payloads()]
        await a.close(), await b.close()
    run(go())


def test_a_delayed_message_arrives_no_sooner_than_its_delay():
    async def go():
        model = LinkModel(1, LinkSettings(delay_ms=80))
        a, b, inbox = await pair(model)
        loop = asyncio.get_running_loop()
        began = loop.time()
        assert a.send(2, b"late")
        await asyncio.sleep(0.03)
        assert inbox.got == []  # still held at the sender
        await eventually(lambda: inbox.got, what="the delayed message")
        assert loop.time() - began >= 0.08
        assert model.stats[2].delayed == 1
        await a.close(), await b.close()
    run(go())


def test_jittered_messages_may_overtake_each_other_but_all_arrive():
    async def go():
        model = LinkModel(1, LinkSettings(delay_ms=20, jitter_ms=15, link_seed=3))
        a, b, inbox = await pair(model)
        for i in range(60):
            assert a.send(2, b"%d" % i)
        await eventually(lambda: len(inbox.got) == 60, what="all 60 messages")
        order = [int(p) for p in inbox.payloads()]
        assert sorted(order) == list(range(60)) and order != list(range(60))  # reordering is allowed
        await a.close(), await b.close()
    run(go())


def test_a_peer_out_of_range_hears_nothing_until_it_comes_back():
    async def go():
        where = {1: (0.0, 0.0), 2: (0.5, 0.0)}
        changes = []
        model = LinkModel(1, LinkSettings(range=1.0), where.get, lambda *c: changes.append(c))
        a, b, inbox = await pair(model)
        await send_until(a, 2, inbox, b"near")
        where[2] = (3.0, 4.0)  # 5 m away: beyond range
        for i in range(10):
            assert not a.send(2, b"far %d" % i)
        assert model.stats[2].out_of_range == 10 and model.out_of_range == {2: 5.0}
        assert changes == [(2, False, 5.0)]  # said once, not once a message
        where[2] = (0.0, 0.9)
        await send_until(a, 2, inbox, b"back")
        assert not any(p.startswith(b"far") for p in inbox.payloads())
        assert changes[1][:2] == (2, True) and model.out_of_range == {}
        await a.close(), await b.close()
    run(go())


def test_an_unknown_position_is_not_judged_out_of_range():
    model = LinkModel(1, LinkSettings(range=0.01), {1: (0.0, 0.0)}.get)
    assert model.judge(2) == 0.0


def test_a_pair_override_shapes_that_pair_alone_both_ways():
    links = Settings.from_dict({"links": {"delay_ms": 5, "pair": [{"a": 0, "b": 3, "loss": 1.0}]}}).links
    assert LinkModel(0, links).judge(3) is None and LinkModel(3, links).judge(0) is None
    assert LinkModel(0, links).judge(1) == pytest.approx(0.005)
    assert links.link(3, 0).delay_ms == 5  # what the pair leaves out is the table's
    changed = links.changed({"delay_ms": 50.0}, pair=(3, 0))
    assert changed.link(0, 3).delay_ms == 50 and changed.link(0, 3).loss == 1.0 and changed.link(0, 1).delay_ms == 5


def test_draws_are_replayable_per_node_and_differ_between_nodes():
    settings = LinkSettings(delay_ms=20, jitter_ms=10, loss=0.05, link_seed=11)

    def draws(node):
        model = LinkModel(node, settings)
        return [model.judge(9) for _ in range(200)]
    assert draws(1) == draws(1)
    assert draws(1) != draws(2)
    held = [d for d in draws(1) if d is not None]
    assert all(0.010 <= d <= 0.030 for d in held) and len(held) < 200


def test_the_admin_rpc_is_not_shaped():
    async def go():
        model = LinkModel(1, LinkSettings(loss=1.0, delay_ms=500))
        a = await transport(1, on_admin=lambda req: {"pong": req["n"]}, links=model)
        reply = await asyncio.wait_for(admin_request(a.address, CLUSTER, TOKEN, {"n": 4}), 0.4)
        assert reply == {"pong": 4}
        await a.close()
    run(go())


def test_links_settings_read_back_and_refuse_bad_values():
    s = Settings.from_dict({"links": {"delay_ms": 20, "jitter_ms": 10, "loss": 0.05, "range": 3,
                                      "pair": [{"a": 0, "b": 3, "loss": 1}]}})
    assert Settings.from_dict(tomllib.loads(s.to_toml())) == s
    assert Settings.from_dict(tomllib.loads(Settings().to_toml())) == Settings()
    for bad, says in [({"loss": 1.5}, "loss must be a probability"), ({"delay_ms": -1}, "delay_ms must be"),
                      ({"pair": [{"a": 1}]}, "needs both a and b"), ({"pair": [{"a": 1, "b": 1}]}, "two different"),
                      ({"pair": [{"a": 0, "b": 1, "lost": 1}]}, "unknown key"), ({"range": "far"}, "expected float")]:
        with pytest.raises(SettingsError, match=says):
            Settings.from_dict({"links": bad})
