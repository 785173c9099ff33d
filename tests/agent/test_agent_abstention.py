"""Issue 16 item 2, the operator's side: a node that abstains from elections
(its storage lost synced entries: rafting/raft/lost_tail.py) says what it
lost and what it waits for -- in its status and events.csv --, says when the
abstention ends, and can be told to end it (the admin op `forget_lost_tail`,
`rafting-node --forget-lost-tail`), with a warning that names the risk; the
end is durable before the op answers."""

from __future__ import annotations

import asyncio
import logging

import pytest

from rafting import abstention, node_cli
from rafting.agent.node import AgentNode
from rafting.driver import ReadyDriver
from rafting.raft import AppendEntries, ClusterConfig, Entry, EntryKind, HardState, Ready
from rafting.raft.codec import encode_config_bytes
from rafting.records import read_events
from rafting.settings import Settings
from rafting.storage import DiskStorage

LOST_TERM = 3


@pytest.fixture
def open_node(tmp_path, open_agent):
    """open_node(lost_term): node 0 of a 3-agent cluster, never listening,
    whose disk says it lost synced entries in term `lost_term` (0: none)."""

    def open_(lost_term: int = LOST_TERM) -> AgentNode:
        store = DiskStorage.open(tmp_path / "0" / "raft")
        store.save_hard_state(HardState(term=lost_term or 1, lost_tail_term=lost_term))
        store.close()
        return open_agent(0, "--agents", "3")

    return open_


def _events(node: AgentNode) -> list[tuple[str, str]]:
    node.telemetry.events.close()
    return [(e.type, e.detail) for e in read_events(node.telemetry.events.path)]


def test_an_abstaining_node_says_in_its_status_what_it_lost_and_what_it_waits_for(open_node):
    node = open_node()
    assert node.raft.lost_tail_term == LOST_TERM
    assert node.telemetry.status()["abstains"] == "lost synced entries in term 3; waits for a leader of a term after 3"
    node.raft.lost_tail_index = 812  # storage knew how far its synced log reached (S)
    assert node.telemetry.status()["abstains"] == \
        "lost synced entries in term 3; waits for a leader's log through index 812"


def test_a_node_that_does_not_abstain_says_nothing_of_it(open_node):
    assert "abstains" not in open_node(0).telemetry.status()


def test_the_end_of_an_abstention_is_an_abstain_row_once_its_hard_state_is_saved(open_node):
    node = open_node()
    config = ClusterConfig(frozenset({0, 1, 2}))
    # A leader of a later term: matching it up to one of its own entries ends the abstention.
    node.raft.step(1, AppendEntries(LOST_TERM + 1, 1, 0, 0,
                                    (Entry(1, LOST_TERM + 1, EntryKind.CONFIG, encode_config_bytes(config)),), 0))
    node.process()
    assert node.raft.lost_tail_term == 0
    assert node.storage.hard_state.lost_tail_term == 0
    rows = [d for t, d in _events(node) if t == "abstain"]
    assert rows == [abstention.ended(LOST_TERM, 0, 1, LOST_TERM + 1)]
    assert rows[0].startswith("ended: caught up with leader 1 of term 4")


class _Counting:
    """A driver's events that counts how often the hard state is looked at."""

    def __init__(self) -> None:
        self.seen: list[HardState] = []

    def hard_state_saved(self, hs: HardState) -> None:
        self.seen.append(hs)

    def lost_tail(self, *args) -> None: ...

    def restored(self, index: int) -> None: ...

    def compacted(self, index: int) -> None: ...


class _Quiet:
    """Storage, Transport, StateMachine and core at once, doing nothing."""

    applied_index = 0

    def send(self, to, message): ...

    def persist(self, ready): ...

    def apply(self, entries): ...

    def advance(self, ready): ...


def test_the_driver_shows_the_hard_state_to_the_events_only_when_a_ready_carries_one():
    events, quiet = _Counting(), _Quiet()
    driver = ReadyDriver(quiet, quiet, quiet, quiet, events=events)  # type: ignore[arg-type]
    driver.handle(Ready(entries=[Entry(1, 1)]))  # what most Readys of a busy follower are: no hard state
    assert events.seen == []
    driver.handle(Ready(hard_state=HardState(2, 1)))
    assert events.seen == [HardState(2, 1)]


def test_forget_lost_tail_ends_the_abstention_durably_before_it_answers_and_names_the_risk(open_node, caplog):
    node = open_node()

    async def ask():
        return node.admin.handle({"op": "forget_lost_tail"})

    with caplog.at_level(logging.WARNING, logger="rafting.agent.telemetry"):
        answer = asyncio.run(ask())
    assert answer["ok"] and "no longer abstains" in answer["done"]
    assert node.raft.lost_tail_term == 0
    assert node.storage.hard_state.lost_tail_term == 0  # on disk when the answer leaves
    assert abstention.RISK in caplog.text
    rows = [d for t, d in _events(node) if t == "abstain"]
    assert len(rows) == 1 and rows[0].startswith("forgotten by the operator") and abstention.RISK in rows[0]
    assert "lost synced entries in term 3" in rows[0]  # what it had lost, said once more


def test_forget_lost_tail_on_a_node_that_does_not_abstain_is_refused(open_node):
    node = open_node(0)

    async def ask():
        return node.admin.handle({"op": "forget_lost_tail"})

    answer = asyncio.run(ask())
    assert answer["error"].startswith("not abstaining")
    assert [t for t, _ in _events(node)] == []


def test_forget_lost_tail_is_an_act_of_rafting_node_not_a_setting(capsys):
    """Kept in a settings file it would end, unseen, every later abstention."""
    args = node_cli.build_parser().parse_args(["--id", "0", "--forget-lost-tail"])
    assert args.forget_lost_tail
    assert "forget" not in Settings().to_toml()
    from cluster.cli import main

    with pytest.raises(SystemExit):
        main(["up", "--help"])
    assert "--forget-lost-tail" not in capsys.readouterr().out
