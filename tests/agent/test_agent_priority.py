"""A promoted learner gets its CPU priority back (rafting/agent/node.py,
`_set_priority`).  It runs at nice 19, for its process and its session; as
a voter it asks for both back.  Lowering a process's nice is refused to
most users (it needs CAP_SYS_NICE or RLIMIT_NICE), and the node used to
give up there -- leaving its session, the nice that counts between nodes,
at 19, though a session's nice may go back to 0 without privilege.  The
kernel may also ask for a session change again later (EAGAIN: one change a
tenth of a second, system-wide, without CAP_SYS_ADMIN); the ticker does."""

from __future__ import annotations

import asyncio

from rafting.agent import node as node_module
from rafting.raft import RaftNode


def test_a_promoted_learner_refused_its_process_priority_still_gets_its_sessions_back(open_agent, monkeypatch):
    nice = {"process": 0}
    session: list[int] = []
    answers = iter([True, False])  # the learner's 19 is taken; the voter's 0 is asked again later (EAGAIN)

    def setpriority(which, who, value):
        if value < nice["process"]:
            raise PermissionError(13, "Permission denied")  # as for a user without CAP_SYS_NICE
        nice["process"] = value

    def set_session_nice(value):
        session.append(value)
        return next(answers, True)

    monkeypatch.setattr(node_module.os, "getpriority", lambda which, who: nice["process"])
    monkeypatch.setattr(node_module.os, "setpriority", setpriority)
    monkeypatch.setattr(node_module, "set_session_nice", set_session_nice)
    node = open_agent(2, "--agents", "3", "--voters", "1", owns_process=True)
    assert (nice["process"], session) == (19, [19])  # a learner
    monkeypatch.setattr(RaftNode, "is_voter", property(lambda self: True))  # promoted
    node._set_priority()
    assert nice["process"] == 19 and session == [19, 0]  # its process stays at 19 ...

    async def tick_a_little():
        ticker = asyncio.ensure_future(node.ticker())
        await asyncio.sleep(0.1)
        ticker.cancel()

    asyncio.run(tick_a_little())
    assert session == [19, 0, 0] and node._session_nice == 0  # ... its session is back at 0
