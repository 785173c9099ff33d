"""Starting many nodes fast: one pre-imported parent that forks them.

A node's interpreter spends most of its start-up importing numpy, uvloop,
msgpack and the project; a hundred of them doing it side by side on two
cores took minutes of CPU.  The zygote is one process that imports all of
that once and then forks a child per node on request, so a node starts in
milliseconds -- and is still its own OS process, with its own pid, pid file,
session, log file and data directory, killed and restarted by pid as before.

    supervisor --(stdin: one JSON request a line)--> zygote --fork--> node
               <-(stdout: {"pid": P} | {"exit": P, "code": C})--

Orphan protection is kept as a chain: the zygote stops as soon as the
supervisor is no longer its parent (or closes the pipe), and each node is
started with `--exit-with-parent <zygote pid>`, so it stops within a quarter
second of the zygote.  On Linux the kernel's parent-death signal backs both
links (rafting/agent/process.py's `die_with_parent`): a SIGKILLed
supervisor takes the zygote with it, and the zygote its nodes, even a
stopped one.  The zygote reaps its children and reports each exit
status (negative: killed by that signal), which `ForkedProc.poll()` returns
like `subprocess.Popen.poll()`.

The supervisor learns of an exit without asking: a reader thread takes the
zygote's messages as they come, so `poll()` is a dictionary lookup (no lock,
no system call -- the supervisor asks it of a hundred nodes several times a
second), and an `on_exit` callback lets the supervisor's loop wake at once.
The zygote's own death shows as the end of its output.

The supervisor falls back to plain `subprocess` starts when the zygote cannot
be started (see `Launcher`).
"""

from __future__ import annotations

import gc
import json
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

log = logging.getLogger(__name__)


# --- the zygote process ---------------------------------------------------------


def serve(parent: int) -> int:
    import rafting.node_cli  # the imports every node needs, done once ...
    import concurrent.futures.thread, encodings.idna, uvloop  # noqa: E401,F401  -- ... its run's too ...
    rafting.node_cli.build_parser()  # ... and the options' help, read from the settings' source (field_docs)
    from rafting.agent.process import die_with_parent

    die_with_parent()

    gc.collect()
    gc.freeze()  # keep the imported objects out of the children's collections (fewer copied pages)
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the supervisor's to handle
    stdin = sys.stdin.buffer
    buf = b""
    children: set[int] = set()
    while True:
        if os.getppid() != parent:
            return 0
        ready, _, _ = select.select([stdin, r], [], [], 0.25)
        if r in ready:
            os.read(r, 4096)
        _reap(children)
        if stdin in ready:
            chunk = os.read(stdin.fileno(), 65536)
            if not chunk:
                return 0
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                request = json.loads(line)
                pid = _fork(request, [stdin.fileno(), r, w])
                children.add(pid)
                _say({"pid": pid})


def _reap(children: set[int]) -> None:
    while children:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        children.discard(pid)
        _say({"exit": pid, "code": os.waitstatus_to_exitcode(status)})


def _say(message: dict) -> None:
    sys.stdout.write(json.dumps(message) + "\n")
    sys.stdout.flush()


def _fork(request: dict, close: list[int]) -> int:
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGINT):
            signal.signal(sig, signal.SIG_DFL)
        os.setsid()  # a session of its own, as subprocess's start_new_session
        null = os.open(os.devnull, os.O_RDONLY)
        out = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(null, 0)
        os.dup2(out, 1)
        os.dup2(out, 2)
        for fd in set(close + [null, out]) - {0, 1, 2}:
            os.close(fd)
        sys.stdin = open(0, closefd=False)
        sys.stdout = open(1, "w", buffering=1, closefd=False)
        sys.stderr = open(2, "w", buffering=1, closefd=False)
        from rafting import node_cli

        code = node_cli.main(request["argv"]) or 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # pragma: no cover - reported in the node's log
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


# --- the supervisor's side ------------------------------------------------------------


class ForkedProc:
    """What the supervisor needs of a `subprocess.Popen`, for a forked node."""

    def __init__(self, zygote: "Zygote", pid: int) -> None:
        self._zygote = zygote
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self._zygote.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(str(self.pid), timeout)
            time.sleep(0.01)
        return self.returncode

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass


class Zygote:
    def __init__(self, run_path: Path, on_exit: Callable[[], None] | None = None) -> None:
        """`on_exit` is called (in the reader thread) after each exit is
        recorded, and when the zygote itself is gone."""
        env = dict(os.environ)
        # A forked node keeps the zygote's command line (/proc/<pid>/cmdline), so
        # it names the run: cluster/pids.py knows the run's nodes by it.
        self.proc = subprocess.Popen([sys.executable, "-m", "cluster.supervisor.zygote", str(os.getpid()), str(run_path)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                     start_new_session=True)
        self._exits: dict[int, int] = {}  # written by the reader thread only; read without the lock
        self._gone = False  # the reader saw the end of the zygote's output: it has exited
        self._on_exit = on_exit
        self._pids: list[int] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="zygote reader", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                message = json.loads(line)
            except ValueError:
                continue
            with self._cond:
                if "pid" in message:
                    self._pids.append(message["pid"])
                elif "exit" in message:
                    self._exits[message["exit"]] = message["code"]
                self._cond.notify_all()
            if "exit" in message:
                self._tell()
        with self._cond:
            self._gone = True
            self._cond.notify_all()
        self._tell()

    def _tell(self) -> None:
        if self._on_exit is not None:
            try:
                self._on_exit()
            except Exception:  # noqa: BLE001 - e.g. the supervisor's loop already closed
                log.debug("on_exit callback failed", exc_info=True)

    def exit_code(self, pid: int) -> int | None:
        """The exit status of child `pid`, None while it runs.  A lookup in
        what the reader thread recorded: one dict read, atomic under the GIL."""
        code = self._exits.get(pid)
        if code is None and self._gone:
            # The zygote is gone: its children stop on their own; we can only ask the kernel.
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return -signal.SIGKILL
        return code

    def spawn(self, argv: list[str], log_path: Path, timeout: float = 30.0) -> ForkedProc:
        with self._cond:
            self._pids.clear()
            self.proc.stdin.write((json.dumps({"argv": argv, "log": str(log_path)}) + "\n").encode())
            self.proc.stdin.flush()
            if not self._cond.wait_for(lambda: self._pids or self._gone, timeout):
                raise OSError("the zygote did not answer")
            if not self._pids:
                raise OSError(f"the zygote exited (status {self.proc.poll()})")
            return ForkedProc(self, self._pids.pop(0))

    def close(self) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    return serve(int(argv[0]))  # argv[1], the run directory, is there for /proc/<pid>/cmdline


if __name__ == "__main__":
    sys.exit(main())
