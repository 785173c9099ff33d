"""The leader's failure detector (the paper's Table III): a voter silent for
an election timeout is a `failure`; a learner -- sent a heartbeat only once
an election timeout, and run at the lowest priority -- only after
LEARNER_SILENCE_S.  At 100 agents the election-timeout rule applied to
learners named thousands of "failures" in a run where nothing failed."""

from __future__ import annotations

from types import SimpleNamespace

from rafting.agent import telemetry as telemetry_module
from rafting.agent.telemetry import LEARNER_SILENCE_S, Telemetry
from rafting.raft import ClusterConfig, Role
from rafting.records import read_events
from rafting.settings import Settings


def test_a_learner_is_a_failure_only_after_learner_silence_a_voter_after_an_election_timeout(tmp_path, monkeypatch):
    now = [100.0]
    monkeypatch.setattr(telemetry_module.time, "monotonic", lambda: now[0])
    raft = SimpleNamespace(role=Role.LEADER, term=1, config=ClusterConfig(frozenset({1, 2}), frozenset({3})),
                           lost_tail_term=0, lost_tail_index=0)
    machine = SimpleNamespace(swarm=SimpleNamespace(frame=0))
    peers = SimpleNamespace(address_of=lambda node: ("127.0.0.1", 4320 + node))
    settings = Settings()
    t = Telemetry(1, settings, tmp_path, raft, machine, peers, started=now[0])
    t.heard_from(2)
    t.heard_from(3)
    election = settings.raft.election_min_ms / 1000
    assert election < LEARNER_SILENCE_S
    now[0] += (election + LEARNER_SILENCE_S) / 2
    t.watch_followers()
    assert t.silent == {2}
    now[0] += LEARNER_SILENCE_S
    t.watch_followers()
    assert t.silent == {2, 3}
    t.heard_from(3)
    t.watch_followers()
    assert t.silent == {2}
    t.events.close()
    events = [(e.type, e.node) for e in read_events(tmp_path / "events.csv")]
    assert events == [("failure", 2), ("failure", 3), ("recovery", 3)]


def test_a_learner_is_given_both_election_bounds_when_they_are_longer_than_learner_silence(tmp_path, monkeypatch):
    """An idle learner is sent a heartbeat once an election timeout (the
    longest), so with slow timing its silence bound follows the timing."""
    import dataclasses

    now = [100.0]
    monkeypatch.setattr(telemetry_module.time, "monotonic", lambda: now[0])
    raft = SimpleNamespace(role=Role.LEADER, term=1, config=ClusterConfig(frozenset({1}), frozenset({3})),
                           lost_tail_term=0, lost_tail_index=0)
    machine = SimpleNamespace(swarm=SimpleNamespace(frame=0))
    peers = SimpleNamespace(address_of=lambda node: ("127.0.0.1", 4320 + node))
    base = Settings()
    settings = dataclasses.replace(base, raft=dataclasses.replace(base.raft, election_min_ms=1000.0,
                                                                   election_max_ms=2000.0))
    t = Telemetry(1, settings, tmp_path, raft, machine, peers, started=now[0])
    t.heard_from(3)
    now[0] += 2.5  # past LEARNER_SILENCE_S and the longest election timeout, within both bounds
    t.watch_followers()
    assert t.silent == set()
    now[0] += 1.0
    t.watch_followers()
    assert t.silent == {3}
    t.events.close()
