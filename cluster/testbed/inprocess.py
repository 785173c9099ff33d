"""Agent nodes inside the caller's process, for tests and benchmarks.

`InProcessCluster` is a `Testbed` (base.py) whose nodes run on one event
loop in a thread of the caller's process -- real nodes (rafting/agent/
process.py's `Agent`, built by rafting/agent/build.py) over real loopback
TCP and real disks, with the admin RPC reachable as for a process, but no
interpreter to start per node and no signals: a node stops by `Agent.stop`
(what SIGTERM does to a process), and is crashed by cancelling its `run`,
which releases its sockets, files and lock and writes no `stop` row -- as
close to a kill -9 as a process can do to its own code.  Not the same: a
crash lands between two turns of the node's loop, once what it queued has
left (`_crash_quietly`), never between an fsync and the send of its
answer.  Where kill -9, SIGSTOP, pids or exit statuses are what a test is
about, it wants `Cluster` (processes.py).

    with InProcessCluster(tmp_path, agents=3) as c:
        c.start()
        leader = c.wait_leader()
        c.crash(leader)
        c.start_node(leader)             # again, on its own disk

Each node's log lines go to its nodes/<id>/node.log, as a process's would:
a context variable set in the node's task (and so in every task and
callback it spawns) names the node for the harness's log handler.  The
test's own thread only waits and asks; it never touches a node's objects.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextvars
import logging
import threading
from pathlib import Path
from typing import Any, Callable, Iterable, TextIO

from cluster.testbed.base import Testbed, Timeout
from rafting.agent import Agent

log = logging.getLogger(__name__)

STOP_DEADLINE = 5.0  # s from `stop` to a crash
CALL_TIMEOUT = 10.0  # s for the loop's thread to take a call
QUIET_S = 0.5  # s a crash waits at most for the node's queued messages to leave
LOG_FORMAT = "%(asctime)s node {node} %(levelname)s %(name)s: %(message)s"  # rafting/node_cli.py's

_NODE: contextvars.ContextVar[tuple[int, int] | None] = contextvars.ContextVar("inprocess_node", default=None)


class InProcessCluster(Testbed):
    def __init__(self, path: Path, agents: int = 3, **settings: Any) -> None:
        """`settings`: Testbed's (cluster, raft, formation, spare_ports)."""
        super().__init__(path, agents, **settings)
        self._agents: dict[int, Agent] = {}  # the latest agent of each node id
        self._tasks: dict[int, asyncio.Task[int | None]] = {}
        self._ended: dict[int, concurrent.futures.Future[int | None]] = {}  # its exit code; None: crashed
        self._logs = NodeLogs(self)
        self._loop = _new_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name=f"in-process cluster {self.run.path}",
                                        daemon=True)
        self._thread.start()
        self._closed = False

    # --- nodes ------------------------------------------------------------------

    def start(self, ids: Iterable[int] | None = None) -> None:
        for i in self.ids if ids is None else ids:
            self.start_node(i)

    def start_node(self, node_id: int, join: bool = False) -> None:
        """Start node `node_id` on its disk (nodes/<id>/), as rafting-node
        would; it listens a moment later (poll for it, as for a process)."""
        assert not self._closed, "this cluster is stopped"
        assert not self.running(node_id), f"node {node_id} is still running"
        agent = Agent(node_id, self.settings, self.node_dir(node_id), self.token, join=join, owns_process=False)
        ended: concurrent.futures.Future[int | None] = concurrent.futures.Future()
        self._agents[node_id], self._ended[node_id] = agent, ended
        self._tasks[node_id] = self._call(lambda: self._loop.create_task(self._life(node_id, agent, ended),
                                                                           name=f"node {node_id}"))

    async def _life(self, node_id: int, agent: Agent, ended: concurrent.futures.Future[int | None]) -> int | None:
        _NODE.set((id(self), node_id))  # this task's context, and so every task the node spawns
        try:
            code: int | None = await agent.run()
        except asyncio.CancelledError:
            code = None
        except BaseException as exc:
            log.critical("node %d failed outside its own handling", node_id, exc_info=True)
            ended.set_exception(exc)
            raise
        ended.set_result(code)
        return code

    def running(self, node_id: int) -> bool:
        ended = self._ended.get(node_id)
        return ended is not None and not ended.done()

    def live_ids(self) -> list[int]:
        return [i for i in self._ended if self.running(i)]

    def exit_code(self, node_id: int) -> int | None:
        """How node `node_id`'s latest run ended: its exit code (rafting/agent/
        process.py), None if it was crashed.  Raises if it is still running."""
        assert not self.running(node_id), f"node {node_id} is still running"
        return self._ended[node_id].result()

    def wait_exit(self, node_id: int, timeout: float = STOP_DEADLINE) -> int | None:
        """Wait for node `node_id` to end (by itself: a failure it stops on)."""
        try:
            return self._ended[node_id].result(timeout)
        except concurrent.futures.TimeoutError:
            raise Timeout(f"node {node_id} still running after {timeout:g} s") from None

    def stop_node(self, node_id: int, deadline: float = STOP_DEADLINE) -> int | None:
        """Stop node `node_id` as SIGTERM stops a process; crash it if it is
        not done within `deadline`.  Returns its exit code (None: crashed)."""
        if self.running(node_id):
            self._call(self._agents[node_id].stop)
            try:
                self._ended[node_id].result(deadline)
            except concurrent.futures.TimeoutError:
                self._crash(node_id)
        return self._ended[node_id].result()

    def crash(self, node_id: int) -> None:
        """Crash node `node_id` (see the module docstring): a fault of the
        test's, recorded first, as `Cluster.kill` records a SIGKILL."""
        assert self.running(node_id), f"node {node_id} is not running"
        self.record("simulate failure", node_id, "crashed in-process")
        self._crash(node_id)

    def _crash(self, node_id: int) -> None:
        self._call(lambda: self._loop.create_task(self._crash_quietly(node_id)))
        self._ended[node_id].result(CALL_TIMEOUT)

    async def _crash_quietly(self, node_id: int) -> None:
        """Cancel the node's run at a moment it has handed the kernel
        everything it queued for a connected peer (within QUIET_S), hearing
        nothing from then on.
        Cancelled at any moment, a node that had just synced an entry died
        before its answer left far more often than a process killed at a
        random instant does (the loop serves every node, and its turns are
        long): a crash here is a kill between two turns of the node's loop.
        The states a kill leaves between an fsync and its answer are the
        crash-state tests' (tests/storage/test_crash_states.py)."""
        agent, task = self._agents[node_id], self._tasks[node_id]
        end = self._loop.time() + QUIET_S
        while agent.node is not None and _sending(agent.node.net.stats()) and self._loop.time() < end:
            await asyncio.sleep(0)
        if agent.node is not None:
            agent.node.net.block(set(agent.node.net.peers) | set(self.ids))  # from now on it hears nothing
        task.cancel()

    def stop(self, deadline: float = STOP_DEADLINE) -> list[int]:
        """Stop every running node (`stop_node`), then the loop and its
        thread.  Returns the nodes that had to be crashed; raises if a node
        or the loop is still there afterwards.  Idempotent."""
        if self._closed:
            return []
        running = self.live_ids()
        for i in running:
            self._call(self._agents[i].stop)
        crashed = []
        for i in running:
            try:
                code = self._ended[i].result(deadline)
            except concurrent.futures.TimeoutError:
                self._crash(i)
                crashed.append(i)
                code = None
            how = "crashed" if code is None else f"exit status {code}"
            self.record("exit", i, f"{how} (stopped by the test)")  # as Cluster.stop words it
        self._closed = True
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(CALL_TIMEOUT)
        assert not self._thread.is_alive(), "the in-process cluster's loop did not stop"
        left = [t.get_name() for t in asyncio.all_tasks(self._loop) if not t.done()]
        self._loop.close()
        self._logs.close()
        assert not left, f"tasks left running: {left}"
        return crashed

    def __enter__(self) -> InProcessCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _call(self, fn: Callable[[], Any]) -> Any:
        """Run `fn` on the loop's thread; its result (or its exception)."""
        done: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def call() -> None:
            try:
                done.set_result(fn())
            except BaseException as exc:  # handed to the caller
                done.set_exception(exc)

        self._loop.call_soon_threadsafe(call)
        return done.result(CALL_TIMEOUT)


class NodeLogs(logging.Handler):
    """Each node's log lines (the `rafting` loggers', from INFO, as
    rafting-node logs them) into its nodes/<id>/node.log, a line at a
    time; the lines of no node of this cluster are not its business."""

    def __init__(self, cluster: InProcessCluster) -> None:
        super().__init__(logging.INFO)
        self._cluster = cluster
        self._key = id(cluster)
        self._files: dict[int, TextIO] = {}
        self._formatters: dict[int, logging.Formatter] = {}
        self._logger = logging.getLogger("rafting")
        self._level = self._logger.level
        if self._logger.getEffectiveLevel() > logging.INFO:
            self._logger.setLevel(logging.INFO)
        self._logger.addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        node = _NODE.get()
        if node is None or node[0] != self._key:
            return
        node_id = node[1]
        try:
            out = self._files.get(node_id)
            if out is None:
                path = self._cluster.node_dir(node_id) / "node.log"
                path.parent.mkdir(parents=True, exist_ok=True)
                out = self._files[node_id] = open(path, "a", encoding="utf-8")
                self._formatters[node_id] = logging.Formatter(LOG_FORMAT.format(node=node_id))
            out.write(self._formatters[node_id].format(record) + "\n")
            out.flush()
        except Exception:
            self.handleError(record)

    def close(self) -> None:
        self._logger.removeHandler(self)
        self._logger.setLevel(self._level)
        for out in self._files.values():
            out.close()
        self._files.clear()
        super().close()


def _sending(stats: dict[str, Any]) -> bool:
    """Has a transport (its `stats()`) messages queued on a connection that
    is up?  (A link to a peer that is down keeps its queue.)"""
    return any(peer["queued"] and peer["connected"] for peer in stats["peers"].values())


def _new_loop() -> asyncio.AbstractEventLoop:
    """The loop a node process runs on (rafting/node_cli.py): uvloop's where there is one."""
    try:
        import uvloop
    except ImportError:  # pragma: no cover - uvloop is a dependency, but not on every platform
        return asyncio.new_event_loop()
    return uvloop.new_event_loop()
