"""Issue 9 item 2: an exception after a Ready was taken (and before
`advance`), or in any background task, stops the node at once with a logged
traceback and a non-zero exit code -- it used to be swallowed by the event
loop while the process lived on, campaigning on a log it had not persisted."""

import asyncio
import logging

import pytest

from cluster.ports import free_base_port
from rafting.agent import EXIT_INTERNAL_ERROR, Agent
from cluster.testbed.processes import make_settings
from rafting.raft import RaftNode
from rafting.storage import DiskStorage

HOST = "127.0.0.1"


def _run(agent: Agent, timeout: float = 10.0) -> int:
    async def main() -> int:
        return await asyncio.wait_for(agent.run(), timeout)
    return asyncio.run(main())


def _bad_append(monkeypatch):
    """Storage raises something that is not a StorageError mid-Ready."""
    def append(self, entries):
        raise ValueError("entry index 9 does not follow the log (expected 4)")
    monkeypatch.setattr(DiskStorage, "append", append)


def _bad_tick(monkeypatch):
    def tick(self):
        raise RuntimeError("tick went wrong")
    monkeypatch.setattr(RaftNode, "tick", tick)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("fault, message", [
    (_bad_append, "processing a Ready failed"),
    (_bad_tick, "background task 'node 0 ticker' failed"),
])
def test_an_unexpected_exception_stops_the_node_with_a_traceback(tmp_path, caplog, monkeypatch, fault, message):
    settings = make_settings(1, free_base_port(HOST, 1))
    fault(monkeypatch)
    agent = Agent(0, settings, tmp_path / "node0", token="t0ken")
    with caplog.at_level(logging.CRITICAL, logger="rafting.agent"):
        code = _run(agent)
    assert code == EXIT_INTERNAL_ERROR
    records = [r for r in caplog.records if message in r.getMessage()]
    assert records, caplog.text
    assert records[0].exc_info is not None  # the traceback is logged
    events = (tmp_path / "node0" / "events.csv").read_text()
    assert f"exit code {EXIT_INTERNAL_ERROR}" in events
