"""The leader's failure detector (the paper's Table III; the rules are
rafting/agent/silence.py's): a peer is named failed only on evidence -- its
process gone (our connection to it closed) and silent since for its bound
(a voter an election timeout, a learner LEARNER_SILENCE_S), or silent for
HANG_SILENCE_S with its connection open, or, never heard, once a bound that
grows with the start-up is over.  At 100 agents the old rules named 75
`failure` rows in a run where nothing failed (issue 22): learners still
connecting or only starved, and a leader's own lateness turned into every
learner's "recovery" and, a second later, its "failure"."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest

from rafting.agent import telemetry as telemetry_module
from rafting.agent.silence import (FIRST_CONTACT_FACTOR, FIRST_CONTACT_S, HANG_FACTOR, HANG_SILENCE_S,
                                   LEARNER_SILENCE_S)
from rafting.agent.telemetry import Telemetry
from rafting.raft import ClusterConfig, Role
from rafting.records import read_events
from rafting.settings import Settings

VOTERS = frozenset({1, 2})
LEARNERS = frozenset({3, 4})


@pytest.fixture
def clock(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(telemetry_module.time, "monotonic", lambda: now[0])
    return now


def leader_telemetry(tmp_path, settings: Settings | None = None, voters=VOTERS, learners=LEARNERS,
                     raft=None, closed: set[int] | None = None) -> Telemetry:
    """Node 1's telemetry, once it has become the leader of term 1 (its `observe` saw it).
    `closed`: the peers whose process its transport says is gone (Transport.closed_by_peer)."""
    if raft is None:
        raft = SimpleNamespace(role=Role.FOLLOWER, term=1, config=ClusterConfig(voters, learners),
                               lost_tail_term=0, lost_tail_index=0)
    machine = SimpleNamespace(swarm=SimpleNamespace(frame=0))
    peers = SimpleNamespace(address_of=lambda node: ("127.0.0.1", 4320 + node))
    t = Telemetry(1, settings or Settings(), tmp_path, raft, machine, peers, started=telemetry_module.time.monotonic())
    t.peer_gone = (set() if closed is None else closed).__contains__
    t.observe()
    raft.role = Role.LEADER
    t.observe()
    return t


def rows(t: Telemetry, tmp_path) -> list[tuple[str, int]]:
    t.events.close()
    return [(e.type, e.node) for e in read_events(tmp_path / "events.csv") if e.type in ("failure", "recovery")]


def test_a_killed_learner_is_a_failure_after_learner_silence_a_killed_voter_after_an_election_timeout(
        tmp_path, clock):
    closed: set[int] = set()
    t = leader_telemetry(tmp_path, learners=frozenset({3}), closed=closed)
    t.heard_from(2)
    t.heard_from(3)
    closed.add(2)  # SIGKILL: their kernels close our connections to them
    closed.add(3)
    election = Settings().raft.election_min_ms / 1000
    assert election < LEARNER_SILENCE_S
    clock[0] += (election + LEARNER_SILENCE_S) / 2
    t.watch_followers()
    assert t.silent == {2}
    clock[0] += LEARNER_SILENCE_S
    t.watch_followers()
    assert t.silent == {2, 3}
    t.heard_from(3)  # restarted
    t.watch_followers()
    assert t.silent == {2}
    assert rows(t, tmp_path) == [("failure", 2), ("failure", 3), ("recovery", 3)]
    details = [e.detail for e in read_events(tmp_path / "events.csv") if e.type == "failure"]
    assert details == ["silent for an election timeout, its connection lost",
                       f"silent for {LEARNER_SILENCE_S:g} s, its connection lost (a learner)"]


def test_a_killed_learner_is_given_both_election_bounds_when_they_are_longer_than_learner_silence(tmp_path, clock):
    """An idle learner is sent a heartbeat once an election timeout (the
    longest), so with slow timing its silence bound follows the timing."""
    closed: set[int] = set()
    base = Settings()
    settings = dataclasses.replace(base, raft=dataclasses.replace(base.raft, election_min_ms=1000.0,
                                                                   election_max_ms=2000.0))
    t = leader_telemetry(tmp_path, settings, voters=frozenset({1}), learners=frozenset({3}), closed=closed)
    t.heard_from(3)
    closed.add(3)
    clock[0] += 2.5  # past LEARNER_SILENCE_S and the longest election timeout, within both bounds
    t.watch_followers()
    assert t.silent == set()
    clock[0] += 1.0
    t.watch_followers()
    assert t.silent == {3}


def test_a_peer_silent_with_its_connection_open_is_a_failure_only_after_hang_silence(tmp_path, clock):
    """Stopped, cut off, or only starved -- a learner at nice 19 on a loaded
    machine answers seconds late: without its connection closed, silence
    alone names it only after HANG_SILENCE_S."""
    t = leader_telemetry(tmp_path)
    passing(t, clock, [2, 3, 4], 1.0)
    passing(t, clock, [4], HANG_SILENCE_S * 0.9)
    t.watch_followers()
    assert t.silent == set()
    passing(t, clock, [4], HANG_SILENCE_S * 0.2)
    t.watch_followers()
    assert t.silent == {2, 3}
    details = [e.detail for e in read_events(tmp_path / "events.csv") if e.type == "failure"]
    assert details == [f"silent for {HANG_SILENCE_S:g} s, its connection open",
                       f"silent for {HANG_SILENCE_S:g} s, its connection open (a learner)"]


def test_the_hang_bound_grows_with_the_longest_silence_a_live_peer_came_back_from(tmp_path, clock):
    """On a machine where live learners go quiet for 4 s and answer again,
    a silence of 6 s is no evidence: the bound becomes HANG_FACTOR times
    the longest such silence.  A peer named failed and heard again was not
    live meanwhile, and does not stretch it."""
    t = leader_telemetry(tmp_path)
    quiet = 0.8 * HANG_SILENCE_S
    passing(t, clock, [2, 3, 4], 1.0)
    passing(t, clock, [2, 4], quiet)
    t.heard_from(3)  # back after 0.8 HANG_SILENCE_S
    passing(t, clock, [2, 3], HANG_SILENCE_S * 1.2)
    t.watch_followers()
    assert t.silent == set()  # 4 silent for 1.2 HANG_SILENCE_S: within HANG_FACTOR x 0.8
    passing(t, clock, [2, 3], HANG_FACTOR * quiet - HANG_SILENCE_S * 1.2 + 0.1)
    t.watch_followers()
    assert t.silent == {4}
    passing(t, clock, [2, 3], 100.0)
    t.heard_from(4)  # named failed, back after 100 s
    t.watch_followers()
    assert t.silent == set()
    passing(t, clock, [2, 3], HANG_FACTOR * quiet + 0.1)
    t.watch_followers()
    assert t.silent == {4}  # the 100 s did not stretch the bound


def passing(t: Telemetry, clock, peers, seconds: float, step: float = 0.1) -> None:
    """`seconds` pass; `peers` answer every `step`."""
    for _ in range(round(seconds / step)):
        clock[0] += step
        for peer in peers:
            t.heard_from(peer)


def test_a_peer_reached_again_after_its_connection_was_lost_is_judged_as_connected(tmp_path, clock):
    """Killed and restarted: the transport reaches its new process, so the
    old loss is no evidence any more."""
    closed: set[int] = set()
    t = leader_telemetry(tmp_path, learners=frozenset(), closed=closed)
    t.heard_from(2)
    closed.add(2)
    clock[0] += 0.05
    t.heard_from(2)
    closed.discard(2)  # connected again
    clock[0] += 1.0
    t.watch_followers()
    assert t.silent == set()


def test_a_peer_never_heard_from_is_still_connecting_until_the_start_up_bound(tmp_path, clock):
    """Issue 22: at start-up a learner may need seconds to open the
    connection its answers travel on; it is not a failure meanwhile -- nor
    is a voter the leader has not heard from yet -- but one never heard at
    all is named once FIRST_CONTACT_S is over."""
    t = leader_telemetry(tmp_path)
    for _ in range(int(FIRST_CONTACT_S * 10) - 1):
        clock[0] += 0.1
        t.heard_from(3)  # one learner answers; the other peers have not been heard yet
        t.watch_followers()
    assert t.silent == set()
    clock[0] += 0.2
    t.heard_from(3)
    t.watch_followers()
    assert t.silent == {2, 4}
    details = [e.detail for e in read_events(tmp_path / "events.csv") if e.type == "failure"]
    never = f"never heard from in {FIRST_CONTACT_S:g} s"
    assert details == [never, f"{never} (a learner)"]


def test_a_peer_never_heard_whose_connection_was_lost_is_gone(tmp_path, clock):
    """Killed before it answered anything: its process took our connection
    and is gone -- no start-up bound to wait out."""
    closed: set[int] = set()
    t = leader_telemetry(tmp_path, closed=closed)
    closed.add(4)
    clock[0] += LEARNER_SILENCE_S + 0.05
    t.heard_from(2)
    t.heard_from(3)
    t.watch_followers()
    assert t.silent == {4}

def test_the_never_heard_bound_grows_with_the_slowest_first_contact(tmp_path, clock):
    """A start-up that is still bringing peers in (the last one first heard
    late) is given FIRST_CONTACT_FACTOR times that long before the rest
    are named."""
    t = leader_telemetry(tmp_path)
    t.heard_from(2)
    clock[0] += FIRST_CONTACT_S * 0.8
    t.heard_from(3)  # first heard 0.8 FIRST_CONTACT_S into the lead
    t.heard_from(2)
    clock[0] += FIRST_CONTACT_S * 0.3
    t.heard_from(2)
    t.heard_from(3)
    t.watch_followers()
    assert t.silent == set()  # 1.1 FIRST_CONTACT_S: within twice the slowest first contact
    clock[0] = 100.0 + FIRST_CONTACT_FACTOR * FIRST_CONTACT_S * 0.8 + 0.05
    t.heard_from(2)
    t.heard_from(3)
    t.watch_followers()
    assert t.silent == {4}


def test_the_old_leader_heard_as_a_follower_is_a_failure_an_election_timeout_into_the_new_lead(tmp_path, clock):
    """A killed leader gets its row as fast as before: its successor heard
    it (its heartbeats) before it led, so the heard-then-silent bound holds."""
    closed: set[int] = set()
    t = leader_telemetry(tmp_path, voters=frozenset({1, 2, 5}), learners=frozenset(), closed=closed)
    t.heard_from(2)
    t.heard_from(5)  # heard only before the lead began, as node 1's leader
    closed.add(5)  # killed
    election = Settings().raft.election_min_ms / 1000
    t.heard_from(2)
    clock[0] += election * 0.9
    t.heard_from(2)
    t.watch_followers()
    assert t.silent == set()
    clock[0] += election * 0.2
    t.watch_followers()
    assert t.silent == {5}


def test_the_leaders_own_lateness_restarts_the_watch_but_recovers_nobody(tmp_path, clock):
    """The leader was stopped or starved: nobody's silence counts from
    before it -- and a peer named failed is not "heard from again" by that."""
    closed: set[int] = set()
    t = leader_telemetry(tmp_path, learners=frozenset({3}), closed=closed)
    t.heard_from(2)
    t.heard_from(3)
    closed.add(2)
    closed.add(3)
    clock[0] += LEARNER_SILENCE_S + 0.1
    t.watch_followers()
    assert t.silent == {2, 3}
    t.forget_silence()
    clock[0] += 0.05
    t.watch_followers()
    assert t.silent == {2, 3}  # no recovery without a message
    t.heard_from(3)
    clock[0] += LEARNER_SILENCE_S * 0.9  # 3 silent again, but for less than its bound
    t.watch_followers()
    assert t.silent == {2}
    assert rows(t, tmp_path) == [("failure", 2), ("failure", 3), ("recovery", 3)]


def test_a_lateness_of_the_leader_does_not_count_against_a_peer_heard_before_it(tmp_path, clock):
    closed: set[int] = set()
    t = leader_telemetry(tmp_path, learners=frozenset(), closed=closed)
    t.heard_from(2)
    closed.add(2)
    election = Settings().raft.election_min_ms / 1000
    clock[0] += election * 5  # the leader's loop did not run (SIGSTOP)
    t.forget_silence()
    t.watch_followers()
    assert t.silent == set()
    clock[0] += election * 1.1
    t.watch_followers()
    assert t.silent == {2}


def test_once_the_run_ends_no_peer_is_named_failed(tmp_path, clock):
    """The supervisor stops every follower before the leader (cluster's
    _stop_all): their silence then is a stop, not a failure."""
    t = leader_telemetry(tmp_path, learners=frozenset({3}))
    t.heard_from(2)
    t.heard_from(3)
    t.run_ending()
    clock[0] += FIRST_CONTACT_S * 3
    t.watch_followers()
    assert t.silent == set()
    assert rows(t, tmp_path) == []


def test_a_new_lead_starts_a_new_watch(tmp_path, clock):
    """Deposed and elected again: the silent set and the first contacts of
    the old lead are gone; a peer named failed then is judged anew."""
    closed: set[int] = set()
    raft = SimpleNamespace(role=Role.FOLLOWER, term=1, config=ClusterConfig(VOTERS, frozenset()),
                           lost_tail_term=0, lost_tail_index=0)
    t = leader_telemetry(tmp_path, raft=raft, closed=closed)
    t.heard_from(2)
    closed.add(2)
    clock[0] += 1.0
    t.watch_followers()
    assert t.silent == {2}
    raft.role, raft.term = Role.FOLLOWER, 2
    t.observe()
    raft.role, raft.term = Role.LEADER, 3
    t.observe()
    assert t.silent == set()
    clock[0] += 0.05
    t.watch_followers()
    assert t.silent == set()
