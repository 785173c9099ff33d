"""Issue 17 item 9: one leader per term is judged by the nodes' `leader`
rows, so every node that acted as a leader must have written one -- not
only a leader still in office when its telemetry next looked
(`Telemetry.observe`, after each Ready).  A leader's messages carry its
term; the row is written before the first of them leaves (rafting/driver.py)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from rafting.agent.telemetry import Telemetry
from rafting.raft import AppendEntries, RequestVote, RequestVoteResponse, Role
from rafting.records import read_events
from rafting.settings import Settings
from rafting.storage import StorageError
from tests.raft.harness import Network


class _FullDisk:
    """A node's storage once its disk is full: every write fails."""

    def __init__(self, storage) -> None:
        self._storage = storage

    def persist(self, ready) -> None:
        raise StorageError("disk full: No space left on device")

    def __getattr__(self, name):
        return getattr(self._storage, name)


def _telemetry(tmp_path, raft) -> Telemetry:
    machine = SimpleNamespace(swarm=SimpleNamespace(frame=0))
    peers = SimpleNamespace(address_of=lambda node: ("127.0.0.1", 4320 + node))
    return Telemetry(raft.id, Settings(), tmp_path, raft, machine, peers, started=0.0)


def _candidate(net: Network, node: int) -> None:
    """`node` asks for votes in a real election; its votes are on their way back, not delivered."""
    net.campaign(node)
    net.deliver_all(pick=lambda e: isinstance(e.msg, RequestVote)
                    or (isinstance(e.msg, RequestVoteResponse) and e.msg.pre_vote))
    assert net.nodes[node].role is Role.CANDIDATE


def test_a_leader_that_stops_before_it_is_observed_has_its_leader_row(tmp_path):
    """Node 1 wins term 1; its Ready sends AppendEntries at once (before it
    persists, thesis §10.2.1), then its disk is full and the node stops --
    `observe` never looks again.  The followers heard a leader of term 1
    whose events.csv said nothing of it."""
    net = Network()
    _candidate(net, 1)
    raft = net.nodes[1]
    t = _telemetry(tmp_path, raft)
    t.observe()
    driver = net.drivers[1]
    driver.events, driver.storage = t, _FullDisk(driver.storage)
    with pytest.raises(StorageError):
        net.deliver(lambda e: e.dst == 1)
    t.close()
    sent = [e.msg for e in net.sent_of(AppendEntries, src=1)]
    assert sent and all(m.term == 1 for m in sent)  # it acted as leader of term 1
    rows = [(e.type, e.node, e.term) for e in read_events(tmp_path / "events.csv")]
    assert rows == [("candidate", 1, 1), ("leader", 1, 1)]


def test_a_leader_observed_in_office_writes_one_leader_row_and_its_stepdown(tmp_path):
    net = Network()
    _candidate(net, 1)
    t = _telemetry(tmp_path, net.nodes[1])
    t.observe()
    net.drivers[1].events = t
    net.deliver(lambda e: e.dst == 1)  # its votes: it leads, and its Ready sends AppendEntries
    assert t.observe().leader
    net.step(1, 3, AppendEntries(5, 3, 0, 0, (), 0))  # a leader of term 5 deposes it
    t.observe()
    t.close()
    rows = [(e.type, e.term) for e in read_events(tmp_path / "events.csv")]
    assert rows == [("candidate", 1), ("leader", 1), ("stepdown", 5)]
