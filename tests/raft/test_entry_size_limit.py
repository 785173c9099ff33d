"""Proposals have a size limit, so an AppendEntries always fits a frame.

A leader's AppendEntries carries at most `max_entries_per_message` entries
and `max_message_data` bytes of their data; the wire adds a bounded header
per entry (`codec.max_append_entries_size`).  Without a limit on a single
proposal, a command just under the frame limit was accepted and the
AppendEntries carrying it -- a few bytes longer, more past index 65,535,
whose number takes 5 bytes -- could not be sent (`Transport.send` raised
inside the agent's loop).
"""

from __future__ import annotations

import random

import pytest

from rafting.net.framing import DEFAULT_MAX_FRAME_SIZE
from rafting.raft import (
    AppendEntries, AppendEntriesResponse, ClusterConfig, Entry, EntryKind, EntryTooLarge, HardState, RaftNode, RaftSettings,
    RequestVote, RequestVoteResponse, Role, Snapshot, SnapshotMeta,
)
from rafting.raft_wire import encode, max_append_entries_size
from rafting.settings import Settings, SettingsError

CONFIG = ClusterConfig(frozenset({1, 2, 3}))
FAR = 2**32 + 7  # an index whose number takes msgpack's widest form


def _leader_at(index: int, settings: RaftSettings = RaftSettings()) -> RaftNode:
    """Node 1 as leader of a log compacted through `index`, term 5."""
    node = RaftNode(1, settings, random.Random(1), initial_config=CONFIG, hard_state=HardState(5, None),
                    snapshot=Snapshot(SnapshotMeta(index, 5, CONFIG), b"s"), entries=[])
    for _ in range(settings.election_ticks_max * 3):
        node.tick()
        if node.role is not Role.FOLLOWER:
            break
    for _ in range(2):  # the pre-vote, then the vote
        term = node.term + (1 if node.role is Role.PRE_CANDIDATE else 0)
        pre = node.role is Role.PRE_CANDIDATE
        while node.has_ready():
            node.advance(node.ready())
        for peer in (2, 3):
            node.step(peer, RequestVoteResponse(term, True, pre_vote=pre))
    assert node.role is Role.LEADER, node.role
    return node


def _sent_appends(node: RaftNode) -> list[AppendEntries]:
    """Run the leader against two followers that accept everything; every
    AppendEntries it sent."""
    out = []
    while node.has_ready():
        rd = node.ready()
        node.advance(rd)
        for peer, m in rd.early_messages + rd.messages:
            if isinstance(m, AppendEntries):
                out.append(m)
                node.step(peer, AppendEntriesResponse(m.term, True, m.prev_log_index + len(m.entries)))
    return out


def test_a_proposal_past_the_entry_limit_is_refused_with_a_clear_error():
    node = _leader_at(FAR)
    _sent_appends(node)
    last = node.log.last_index
    with pytest.raises(EntryTooLarge, match="exceeds the limit of"):
        node.propose(b"x" * (DEFAULT_MAX_FRAME_SIZE - 64))  # fitted the admin frame; not an AppendEntries
    assert node.log.last_index == last  # nothing appended


def test_an_append_entries_carrying_the_largest_allowed_entry_fits_a_frame_at_any_index():
    s = RaftSettings()
    for at in (10, 70_000, FAR):
        node = _leader_at(at)
        _sent_appends(node)  # the followers catch up: replicating, not probing
        node.propose(b"x" * s.max_entry_bytes)
        for _ in range(s.max_entries_per_message + 3):  # and a full batch of small ones behind it
            node.propose(b"y" * (s.max_bytes_per_message // s.max_entries_per_message))
        appends = _sent_appends(node)
        assert any(len(m.entries) == 1 and len(m.entries[0].data) == s.max_entry_bytes for m in appends)
        for m in appends:
            n = len(encode(m))
            assert n <= max_append_entries_size(len(m.entries), sum(len(e.data) for e in m.entries))
            assert n <= DEFAULT_MAX_FRAME_SIZE


def test_the_wire_bound_holds_for_the_widest_numbers():
    s = RaftSettings()
    big = 2**63 - 1
    entries = tuple(Entry(big - s.max_entries_per_message + i, big, EntryKind.NORMAL, b"z" * 100)
                    for i in range(s.max_entries_per_message))
    m = AppendEntries(big, big, big, big, entries, big)
    assert len(encode(m)) <= max_append_entries_size(len(entries), 100 * len(entries))
    worst = max_append_entries_size(s.max_entries_per_message, s.max_message_data)
    assert worst <= DEFAULT_MAX_FRAME_SIZE


def test_settings_that_would_let_an_append_entries_outgrow_a_frame_are_refused():
    with pytest.raises(SettingsError, match="max_entry_bytes"):
        Settings.from_dict({"cluster": {"max_entry_bytes": DEFAULT_MAX_FRAME_SIZE}}).validate()
    Settings.from_dict({"cluster": {"max_entry_bytes": 4 << 20}}).validate()
