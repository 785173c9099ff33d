"""A run directory: where a cluster's files live, and how other shells find it.

    runs/<timestamp>/            runs/latest -> the newest
      cluster.toml               the resolved settings (and the scenario, if any)
      token                      the cluster token (mode 0600)
      supervisor.pid             while the supervisor runs
      control.sock               the supervisor's control socket (UNIX, local only)
      web.url                    the web view's URL with its token (mode 0600), while it serves
      events.csv                 the supervisor's rows; merged with the nodes' at the end
      supervisor-events.csv      the supervisor's rows, moved aside by the merge (cluster/record/events.py)
      positions.csv              the committed trajectory
      nodes/<id>/                node.log, pid, address, raft/, applied.csv, positions.csv, events.csv,
                                 status.json (its last status; `stopped`: why a failure stopped it)
      netns.json                 --netns only: the run's namespaces and links (cluster/supervisor/netns.py)
      figures/                   the four panels
      summary.json

What the files hold, read back once, is a `Run` (cluster/record/run.py).

Every verb of `rafting-cluster` that acts on a running cluster opens the run
directory first (`--run-dir`, default `runs/latest`) and fails with one
clear line when it is missing.
"""

from __future__ import annotations

import json
import os
import secrets
import time
from pathlib import Path
from typing import Self

from cluster import pids
from rafting.addresses import AddressBook
from rafting.settings import Settings, SettingsError

DEFAULT_ROOT = Path("runs")
SUPERVISOR_EVENTS = "supervisor-events.csv"


class RunDirError(Exception):
    """The run directory is missing, unreadable or already in use."""


class RunDir:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    # --- finding and making -------------------------------------------------------

    @classmethod
    def create(cls, path: Path | None = None, root: Path = DEFAULT_ROOT) -> Self:
        if path is None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            path = root / stamp
            n = 1
            while path.exists():
                n += 1
                path = root / f"{stamp}-{n}"
        path = Path(path).resolve()  # a run's path is absolute, whoever started it
        sup = cls(path).supervisor_pid()
        if sup is not None:
            raise RunDirError(f"{path} is in use by a running supervisor (pid {sup})")
        if path.exists() and any((path / "nodes").glob("*/raft")):
            raise RunDirError(f"{path} holds an earlier run; give a new --run-dir")
        path.mkdir(parents=True, exist_ok=True)
        run = cls(path)
        latest = path.parent / "latest"
        try:
            if latest.is_symlink() or not latest.exists():
                tmp = path.parent / f".latest-{os.getpid()}"
                tmp.unlink(missing_ok=True)
                tmp.symlink_to(path.name)
                tmp.replace(latest)
        except OSError:
            pass  # `latest` is a convenience
        return run

    @classmethod
    def open(cls, path: Path | None) -> Self:
        """A run directory made by `up`/`run`, or one of nodes started by hand
        (nodes/<id>/ data directories and a token, no cluster.toml: its
        settings are the defaults, as the nodes' own were)."""
        given = path is not None
        path = Path(path) if given else DEFAULT_ROOT / "latest"
        if (path / "cluster.toml").is_file() or _hand_started(path):
            return cls(path.resolve())
        where = (f"{path.absolute()}" if given else
                 f"{path.absolute()} (runs are looked for in ./runs/latest of the current directory, "
                 f"{Path.cwd()}; give --run-dir DIR for another)")
        raise RunDirError(f"no run directory at {where}: no cluster.toml and no nodes/<id>/ "
                          f"with a token; start a cluster with `rafting-cluster up`")

    @property
    def hand_started(self) -> bool:
        """Nodes started by hand (README, "One node by hand"): no cluster.toml."""
        return not self.config_file.is_file()

    # --- paths -----------------------------------------------------------------------

    @property
    def config_file(self) -> Path:
        return self.path / "cluster.toml"

    @property
    def token_file(self) -> Path:
        return self.path / "token"

    @property
    def control_socket(self) -> Path:
        return self.path / "control.sock"

    @property
    def supervisor_pid_file(self) -> Path:
        return self.path / "supervisor.pid"

    @property
    def events_file(self) -> Path:
        return self.path / "events.csv"

    @property
    def supervisor_events_file(self) -> Path:
        """The supervisor's own rows, kept aside once merged, so that merging can be repeated."""
        return self.path / SUPERVISOR_EVENTS

    @property
    def web_url_file(self) -> Path:
        """The web view's URL, token and all (mode 0600), while it serves."""
        return self.path / "web.url"

    @property
    def positions_file(self) -> Path:
        return self.path / "positions.csv"

    @property
    def summary_file(self) -> Path:
        return self.path / "summary.json"

    @property
    def figures(self) -> Path:
        return self.path / "figures"

    def node_dir(self, node_id: int) -> Path:
        return self.path / "nodes" / str(node_id)

    def node_ids(self) -> list[int]:
        nodes = self.path / "nodes"
        if not nodes.is_dir():
            return []
        return sorted(int(p.name) for p in nodes.iterdir() if p.name.isdigit())

    # --- contents -------------------------------------------------------------------

    def write_token(self) -> str:
        token = secrets.token_hex(16)
        fd = os.open(self.token_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(token + "\n")
        return token

    def token(self) -> str:
        try:
            return self.token_file.read_text().strip()
        except OSError as exc:
            raise RunDirError(f"cannot read the cluster token: {exc}") from None

    def settings(self) -> Settings:
        """The run's cluster.toml; for nodes started by hand, the settings the
        lowest-numbered node wrote into its data directory (or the defaults)."""
        path = self.config_file
        if self.hand_started:
            written = [self.node_dir(n) / "settings.toml" for n in self.node_ids()]
            written = [p for p in written if p.is_file()]
            if not written:
                return Settings()
            path = written[0]
        try:
            return Settings.from_file(path)
        except SettingsError as exc:
            raise RunDirError(str(exc)) from None

    def address(self, node_id: int, settings: Settings | None = None) -> tuple[str, int]:
        """Where node `node_id` listens: as recorded when it was started
        (nodes/<id>/address), else as the settings say."""
        try:
            host, port = (self.node_dir(node_id) / "address").read_text().strip().rsplit(":", 1)
            return host.strip("[]"), int(port)
        except (OSError, ValueError):
            return AddressBook.of(settings or self.settings()).address(node_id)

    def pid(self, node_id: int) -> int | None:
        """What the node's pid file says (maybe stale: see `node_pid`)."""
        return _read_int(self.node_dir(node_id) / "pid")

    def stop_reason(self, node_id: int) -> str | None:
        """Why the node's last process stopped, if a failure stopped it and
        it could say so ("disk full: No space left on device"): status.json's
        `stopped`, when that process wrote it (its pid is the pid file's; a
        restarted node's file is its own, and says nothing of the last one)."""
        try:
            status = json.loads((self.node_dir(node_id) / "status.json").read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(status, dict) or not status.get("stopped"):
            return None
        pid = self.pid(node_id)
        return str(status["stopped"]) if pid is not None and status.get("pid") == pid else None

    def node_pid(self, node_id: int) -> int | None:
        """The node's pid if that process is running and is this run's node
        (cluster/pids.py: a stale pid file may name a reused pid)."""
        pid = self.pid(node_id)
        return pid if alive(pid) and pids.is_node(pid, self.path) else None

    def supervisor_pid(self) -> int | None:
        """The supervisor's pid if it runs and is this run's supervisor."""
        pid = _read_int(self.supervisor_pid_file)
        if not (pid and alive(pid)):
            return None
        return pid if pids.is_supervisor(pid, self.path, self.supervisor_pid_file) else None


def _hand_started(path: Path) -> bool:
    return (path / "token").is_file() and any(p.name.isdigit() for p in (path / "nodes").glob("*"))


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def _alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def alive(pid: int | None) -> bool:
    """Is there a process with this pid (and not a zombie)?"""
    if not _alive(pid):
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True
