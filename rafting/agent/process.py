"""One agent process's life: open the node (rafting/agent/node.py), listen,
run its background tasks until told to stop, shut down, and say how it
ended in the exit code.

    0  stopped when asked (SIGTERM, SIGINT, the `shutdown` admin op)
    2  the storage could not be opened            (EXIT_STORAGE)
    3  the network could not be set up            (EXIT_NET)
    4  a write or fsync failed while running      (EXIT_STORAGE_FAILED)
       -- to the log, or to a record file (applied.csv, positions.csv, events.csv)
    5  an unexpected exception in the loop or a background task (EXIT_INTERNAL_ERROR)
    6  this node's copy of the user's law differs from the swarm's (EXIT_LAW_MISMATCH)

A node that a failure stops says why, as far as its disk lets it: in its
log, its last `stop` row and its status.json ("disk full: No space left on
device"; rafting/agent/telemetry.py).

No background task may die silently while the process lives on: the end
of any of them, unless we are stopping, stops the node.

Dying with the parent.  A node started with a parent to follow (the
supervisor, or the zygote that forked it) watches that it is still that
process's child and stops cleanly when it is not.  A watch cannot run while
the node is stopped (SIGSTOP), so on Linux the kernel is asked as well
(`die_with_parent`): SIGKILL when the parent goes, the one signal a stopped
process acts on (a SIGTERM would wait for a SIGCONT no one sends).  That is
a crash, which Raft is built for: what was acknowledged is on disk, the CSV
rows are written a line at a time.
"""

from __future__ import annotations

import asyncio
import ctypes
import logging
import os
import signal
import sys
import time
from collections.abc import Coroutine, Iterable
from pathlib import Path
from typing import Any

from rafting.agent.build import open_node
from rafting.agent.node import EXIT_INTERNAL_ERROR, EXIT_STORAGE_FAILED, AgentNode
from rafting.agent.peers import Address
from rafting.agent.telemetry import failure_reason
from rafting.net import NetError
from rafting.records import RecordError
from rafting.settings import Settings
from rafting.storage import StorageError

log = logging.getLogger(__name__)

EXIT_STORAGE = 2
EXIT_NET = 3
__all__ = ["EXIT_INTERNAL_ERROR", "EXIT_NET", "EXIT_STORAGE", "EXIT_STORAGE_FAILED", "Agent", "die_with_parent"]

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Have the kernel send `sig` to this process when its parent ends
    (Linux; False elsewhere or if refused).  The kernel means the parent
    *thread*: whoever starts us must do it from a thread that lives as long
    as it does (the supervisor and the zygote start nodes from their main
    thread).  A parent already gone is not signalled: the caller still
    checks os.getppid()."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0:
            return True
        log.warning("prctl(PR_SET_PDEATHSIG) refused: %s", os.strerror(ctypes.get_errno()))
    except (OSError, AttributeError) as exc:
        log.warning("no prctl(PR_SET_PDEATHSIG) here: %s", exc)
    return False


class Agent:
    def __init__(self, node_id: int, settings: Settings, data_dir: Path, token: str,
                 peers: dict[int, Address] | None = None, join: bool = False,
                 parent_pid: int | None = None, forget_lost_tail: bool = False,
                 blocked: Iterable[int] = (), owns_process: bool = True) -> None:
        """`owns_process`: this node is the process -- it takes SIGTERM and
        SIGINT as its stop and may set its CPU priority.  A node run in a
        test's process (cluster/testbed/inprocess.py) does neither: it is
        stopped by `stop`, and crashed by cancelling `run`."""
        self.id = node_id
        self.settings = settings
        self.dir = Path(data_dir)
        self.token = token
        self._peers = dict(peers or {})
        self._join = join
        self._parent_pid = parent_pid
        self._forget_lost_tail = forget_lost_tail  # rafting-node --forget-lost-tail: once, at this start
        self._blocked = sorted(blocked)  # the partition in force when the supervisor started us
        self._owns_process = owns_process
        self._stopping = asyncio.Event()
        self._started = time.monotonic()
        self.exit_code = 0
        self.stop_reason = ""  # why a failure stops the node ("disk full: No space left on device")
        self.node: AgentNode | None = None  # once opened (for a harness that runs it in its own process)

    async def run(self) -> int:
        """The node's life; its exit code.  Cancelled, it ends as a killed
        process does: its tasks end, what it holds is released, and it says
        nothing more -- no `stop` row (AgentNode.close)."""
        if self._parent_pid:
            die_with_parent()  # before anything else: a stopped node has no watch
        try:
            node = open_node(self.id, self.settings, self.dir, self.token, self._peers, self._join,
                             self._started, self.stop, owns_process=self._owns_process)
        except (StorageError, RecordError) as exc:
            log.error("cannot open storage (%s): %s", failure_reason(exc), exc)
            return EXIT_STORAGE
        self.node = node
        node.net.block(self._blocked)  # before the first message in or out
        try:
            await node.net.start()
        except NetError as exc:
            log.error("%s", exc)
            await node.close()
            return EXIT_NET
        except asyncio.CancelledError:
            await node.close()
            raise
        if self._owns_process:
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.add_signal_handler(sig, self.stop)
        try:
            await self._live(node)
        except asyncio.CancelledError:
            await node.close()
            raise
        await node.shutdown(self.exit_code, self.stop_reason)
        return self.exit_code

    async def _live(self, node: AgentNode) -> None:
        """From listening until told to stop."""
        raft = node.raft
        log.info("node %d listening on %s (term %d, %d entries, config %s)", self.id, node.peers.address,
                 raft.term, raft.log.last_index, sorted(raft.config.voters))
        node.telemetry.event("start", f"pid {os.getpid()}")
        node.telemetry.save_status()  # so that a full disk later leaves room to say why it stopped
        if self._blocked:
            node.telemetry.event("partition", f"dropping traffic with {self._blocked} (the partition in force)")
        if raft.lost_tail_term:
            node.telemetry.abstaining()
            if self._forget_lost_tail:
                # Saved before anything else runs; should that fail, the node has
                # already been told to stop, and stops below like any other.
                node.admin.forget_lost_tail("the option rafting-node --forget-lost-tail")
        elif self._forget_lost_tail:
            log.info("--forget-lost-tail: this node does not abstain, there is nothing to forget")
        tasks = [self._spawn(node.ticker(), "ticker"), self._spawn(node.frames.run(), "frames")]
        if self._parent_pid:
            tasks.append(self._spawn(self._watch_parent(), "watch-parent"))
        node.process()
        try:
            await self._stopping.wait()
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    def stop(self, code: int = 0, reason: str = "") -> None:
        if not self._stopping.is_set():
            self.exit_code, self.stop_reason = code, reason
            self._stopping.set()

    def _spawn(self, coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[None]:
        task = asyncio.create_task(coro, name=f"node {self.id} {name}")
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[None]) -> None:
        if task.cancelled() or self._stopping.is_set():
            return
        exc = task.exception()
        if exc is None:
            log.critical("background task %r ended unexpectedly; stopping", task.get_name())
        else:
            log.critical("background task %r failed; stopping", task.get_name(), exc_info=exc)
        self.stop(EXIT_INTERNAL_ERROR)

    async def _watch_parent(self) -> None:
        """Die with the supervisor: nodes never outlive it as orphans."""
        while True:
            await asyncio.sleep(0.25)
            if os.getppid() != self._parent_pid:
                log.warning("supervisor %d is gone; stopping", self._parent_pid)
                self.stop()
                return
