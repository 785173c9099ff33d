"""Small run directories made by hand, for the tests of report, check and plots.

The positions and applied rows come from the real replicated state machine
(`Swarm`), so they are what a node would write; every node gets the same
rows, which a test then damages to make the defect it is about.  Events are
given as (seconds after T0, frame, type, node, term, detail).
"""

from __future__ import annotations

from pathlib import Path

from cluster.record.check import check, passed
from cluster.rundir import RunDir
from rafting.formation.models import model
from rafting.formation import FormationSettings, Swarm, init_command
from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, CsvLog, EVENT_FIELDS
from rafting.settings import ClusterSettings, Settings

T0 = 1_700_000_000.0
"""Wall-clock time of the first row of every synthetic run."""


def build_run(path: Path, agents: int = 3, frames: int = 60, nodes: int | None = None,
              **formation) -> tuple[RunDir, dict[int, list[tuple]], list[tuple]]:
    """A run whose every node saw the same `frames` frames of a leader-controlled swarm."""
    path.mkdir(parents=True, exist_ok=True)
    run = RunDir(path)
    settings = Settings(cluster=ClusterSettings(agents=agents), formation=FormationSettings(**formation))
    run.config_file.write_text(settings.to_toml())
    swarm = Swarm(settings.formation)
    assert swarm.apply(init_command(range(agents), settings=settings.formation, law=swarm.law_fingerprint))
    positions = {0: swarm.rows()}
    applied = [(1, 1, "init", swarm.digest())]
    for frame in range(1, frames + 1):
        assert swarm.apply(swarm.next_step_command())
        positions[frame] = swarm.rows()
        applied.append((frame + 1, 1, "step", swarm.digest()))
    extra = tuple(model(settings.formation.dynamics).COLUMNS)  # a node writes its model's state after
    for node in range(agents if nodes is None else nodes):
        write_positions(run, node, [r for f in sorted(positions) for r in positions[f]], POSITION_FIELDS + extra)
        write_applied(run, node, applied)
    return run, positions, applied


def write_positions(run: RunDir, node: int, rows, columns=POSITION_FIELDS) -> None:
    write_csv(run.node_dir(node) / "positions.csv", columns, rows)


def write_applied(run: RunDir, node: int, rows) -> None:
    write_csv(run.node_dir(node) / "applied.csv", APPLIED_FIELDS, rows)


def write_events(run: RunDir, node: int | None, rows) -> None:
    """node None: the supervisor's events.csv; else nodes/<node>/events.csv."""
    path = run.events_file if node is None else run.node_dir(node) / "events.csv"
    write_csv(path, EVENT_FIELDS, [event(*r) for r in rows])


def event(after_s: float, frame, kind: str, node, term, detail: str = "") -> tuple:
    address = "" if node is None else f"127.0.0.1:{4321 + node}"
    blank = lambda v: "" if v is None else v  # noqa: E731
    return (f"{after_s:.6f}", f"{T0 + after_s:.6f}", blank(frame), kind, blank(node), address, blank(term), detail)


def write_csv(path: Path, columns, rows) -> None:
    path.unlink(missing_ok=True)
    log = CsvLog(path, columns)
    log.write_many(rows)
    log.close()


def failover_events(run: RunDir) -> None:
    """Scenario D's story at 10 frames per second: node 0 leads term 1 from
    frame 0, is SIGKILLed at frame 35 (t = 4.5 s), node 1 leads term 2 from
    0.25 s later, finds node 0 silent at frame 37, hands over to node 2 (term
    3), which finds node 0 silent again; node 0 restarts at frame 50 and node
    2 hears from it at frame 51; the run's last frame, 80, is applied at 8.5
    s, and every node stops when `down` asks, at 9 s.  The first frame was
    applied at 0.5 s, after the supervisor's `up` row at 0."""
    write_events(run, None, [
        (0.0, None, "up", None, None, "3 agents"),
        (4.5, 35, "simulate failure", 0, 1, "SIGKILL"),
        (4.51, 35, "exit", 0, None, "killed by SIGKILL"),
        (6.0, 50, "simulate recovery", 0, None, "restart"),
    ])
    write_events(run, 0, [
        (0.0, 0, "start", 0, 0, "pid 100"),
        (0.3, 0, "candidate", 0, 1),
        (0.35, 0, "leader", 0, 1),
        (0.36, 0, "config", 0, 1, "voters [0, 1, 2] learners []"),
        (0.5, 0, "first-frame", 0, 1, "500.0 ms after start"),
        (6.05, 35, "start", 0, 3, "pid 200"),
        (6.1, 50, "first-frame", 0, 3, "50.0 ms after start"),
        (8.52, 80, "last-frame", 0, 3, "2470.0 ms after start"),
        (9.0, 80, "stop", 0, 3, "exit code 0"),
    ])
    write_events(run, 1, [
        (0.0, 0, "start", 1, 0, "pid 101"),
        (0.36, 0, "config", 1, 1, "voters [0, 1, 2] learners []"),
        (0.51, 0, "first-frame", 1, 1, "510.0 ms after start"),
        (4.7, 35, "candidate", 1, 2),
        (4.75, 35, "leader", 1, 2),
        (4.95, 37, "failure", 0, 2, "silent for an election timeout"),
        (5.2, 39, "transfer", 1, 2, "leadership to 2"),
        (5.21, 39, "stepdown", 1, 3),
        (9.0, 80, "stop", 1, 3, "exit code 0"),
    ])
    write_events(run, 2, [
        (0.0, 0, "start", 2, 0, "pid 102"),
        (0.37, 0, "config", 2, 1, "voters [0, 1, 2] learners []"),
        (5.22, 39, "candidate", 2, 3),
        (5.23, 39, "leader", 2, 3),
        (5.45, 41, "failure", 0, 3, "silent for an election timeout"),
        (6.15, 51, "recovery", 0, 3, "heard from again"),
        (6.2, 51, "recovery", 0, 3, "heard from again"),
        (8.5, 80, "last-frame", 2, 3, "8500.0 ms after start"),
        (9.0, 80, "stop", 2, 3, "exit code 0"),
    ])


class Process:
    """A node's process as the supervisor sees it (`poll`, `pid`): running
    until a test sets its `returncode`."""

    pid = 1

    def __init__(self, returncode: int | None = None) -> None:
        self.returncode = returncode

    def poll(self):
        return self.returncode


def supervisor_of(path: Path, live: bool = False):
    """A Supervisor of a 3-agent synthetic run (build_run) that starts nothing."""
    from cluster.supervisor.supervisor import Supervisor

    run, _, _ = build_run(path, agents=3, frames=5)
    (run.path / "token").write_text("t\n")
    return Supervisor(run, run.settings(), live=live)


def printed(run, **kwargs):
    """check's verdicts as `rafting-cluster check` prints them: passed?, one line each."""
    verdicts = check(run, **kwargs)
    return passed(verdicts), [v.line for v in verdicts]


def line(lines, words):
    """The one printed line that holds `words`."""
    (found,) = [x for x in lines if words in x]
    return found
