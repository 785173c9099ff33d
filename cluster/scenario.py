"""Scenario files: a cluster's settings, a schedule of faults, and what the run
must show.

    [scenario]
    name = "F"
    description = "..."
    frames = 120                     # how long the run lasts

    [cluster]                        # any setting of rafting/settings.py,
    agents = 3                       # in its table
    [formation]
    control = "leader"

    [[action]]                       # at a frame: kill, restart, pause, resume,
    frame = 10                       # join, leave, transfer, partition, heal, links
    do = "kill"
    node = 1                         # an id, or leader / follower / next / last-killed

    [[action]]                       # links: some of delay_ms, jitter_ms, loss, range,
    at_s = 20.0                      # [pair = [0, 3]]; at a frame, or at_s seconds
    do = "links"                     # after the run began (frames may stand still)
    range = 1.5

    [expect]                         # checked after the run (see EXPECTATIONS), on
    polygon_order = 3                # top of what `rafting-cluster check` holds
    converged = true                 # every run to

Unknown keys, wrong types and impossible schedules are refused with the
file, the key and the reason.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from cluster.record import check

from cluster.record import summary
from cluster.actions import Action, ActionError
from cluster.record.run import Run
from cluster.rundir import RunDir
from rafting.records import Event, PositionRow
from rafting.settings import SETTINGS_TABLES, Settings, SettingsError, read_toml

EXPECTATIONS = {
    "polygon_order": (int, "agents in the formation at the end, sitting on a regular polygon"),
    "converged": (bool, "every agent in the formation within tolerance of its goal at the end"),
    "max_elections": (int, "at most this many terms with a leader"),
    "elections_only_after_faults": (bool, "every leader after the first follows a leader kill, pause, transfer or partition"),
    "killed_agents_frozen": (bool, "an agent killed and not restarted stops moving within a few frames and stays put"),
    "survivors_converged": (bool, "every agent not killed for good ends within tolerance of its goal"),
    "goals_fixed": (bool, "no agent's goal ever changes"),
    "errors_non_increasing": (bool, "no agent's error grows from one frame to the next while its goal stays put"),
    "events": (list, "event types that must appear in events.csv"),
}


class ScenarioError(ValueError):
    """A scenario file that cannot be run, and why."""


@dataclass
class Scenario:
    name: str
    description: str
    frames: int
    settings: Settings
    actions: list[Action] = field(default_factory=list)
    expect: dict = field(default_factory=dict)
    path: Path | None = None


def load(path: Path) -> Scenario:
    path = Path(path)
    return parse(read_toml(path, ScenarioError, "the scenario file"), str(path), path)


def parse(data: dict, where: str, path: Path | None = None) -> Scenario:
    known = {"scenario", *SETTINGS_TABLES, "action", "expect"}
    unknown = set(data) - known
    if unknown:
        raise ScenarioError(f"{where}: unknown table(s) {sorted(unknown)}; known: {sorted(known)}")
    head = data.get("scenario", {})
    head_keys = {"name": str, "description": str, "frames": int}
    for key, value in head.items():
        if key not in head_keys:
            raise ScenarioError(f"{where}: [scenario] unknown key {key!r}; known: {sorted(head_keys)}")
        if not isinstance(value, head_keys[key]) or isinstance(value, bool):
            raise ScenarioError(f"{where}: [scenario] {key} must be {head_keys[key].__name__}, got {value!r}")
    frames = head.get("frames", 0)
    if frames < 1:
        raise ScenarioError(f"{where}: [scenario] frames must be a positive number of frames")
    try:
        settings = Settings.from_dict({k: data[k] for k in SETTINGS_TABLES if k in data}, where)
        settings = dataclasses.replace(
            settings, cluster=dataclasses.replace(settings.cluster, frames=frames)).validate()
    except SettingsError as exc:
        text = str(exc)
        raise ScenarioError(text if text.startswith(where) else f"{where}: {text}") from None
    actions = []
    raw = data.get("action", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: action must be an array of tables ([[action]])")
    for n, item in enumerate(raw, 1):
        try:
            action = Action.from_dict(item, f"{where}: action {n}")
        except ActionError as exc:
            raise ScenarioError(str(exc)) from None
        if action.frame is None and action.at_s is None:
            raise ScenarioError(f"{where}: action {n} ({action.do}) needs a frame"
                                + (" or at_s" if action.do == "links" else ""))
        if action.frame is not None and action.frame >= frames:
            raise ScenarioError(f"{where}: action {n} ({action.do}) at frame {action.frame} "
                                f"is after the run's last frame {frames}")
        actions.append(action)
    _check_schedule(actions, settings.cluster.agents, where)
    expect = data.get("expect", {})
    for key, value in expect.items():
        if key not in EXPECTATIONS:
            raise ScenarioError(f"{where}: [expect] unknown key {key!r}; known: {sorted(EXPECTATIONS)}")
        kind = EXPECTATIONS[key][0]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ScenarioError(f"{where}: [expect] {key} must be {kind.__name__}, got {value!r}")
    return Scenario(head.get("name", path.stem if path else "scenario"), head.get("description", ""),
                    frames, settings, actions, dict(expect), path)


def _check_schedule(actions: list[Action], agents: int, where: str) -> None:
    """Refuse what cannot happen: a restart of a node that is not down, an
    action on a node that does not exist."""
    known = set(range(agents))
    down: set = set()
    killed_any = False
    for n, action in enumerate(sorted(actions, key=lambda a: (a.frame is None, a.frame or 0)), 1):
        target = action.node
        if action.do == "join":
            for _ in range(action.count):
                known.add(max(known) + 1)
            continue
        for g in action.group:
            if g not in known:
                raise ScenarioError(f"{where}: {action.describe()}: no node {g}")
        if isinstance(target, int) and target not in known:
            raise ScenarioError(f"{where}: {action.describe()}: no node {target} "
                                f"(the cluster has {sorted(known)})")
        if action.do == "kill" and action.signal in ("KILL", "TERM", "INT"):
            killed_any = True
            if isinstance(target, int):
                down.add(target)
        elif action.do == "restart":
            if target == "last-killed" and not killed_any:
                raise ScenarioError(f"{where}: {action.describe()}: nothing is killed before it")
            if isinstance(target, int) and target not in down:
                raise ScenarioError(f"{where}: {action.describe()}: node {target} is not down then")
            down.discard(target)
        elif isinstance(target, int) and target in down:
            raise ScenarioError(f"{where}: {action.describe()}: node {target} is down then")


# --- judging a finished run ---------------------------------------------------------------


def judge(scenario: Scenario, run: RunDir) -> list[tuple[bool, str]]:
    """Each expectation of the scenario, checked against the run's record --
    after the verdict every run gets (`check`: frames contiguous, every
    node's view equal to the run's, applied logs agreeing, one leader per
    term, the final polygon regular), whose verdicts come first."""
    run = Run.of(run)
    expect = scenario.expect
    results = [(v.ok, ("(skipped) " if v.skipped else "") + v.detail)
               for v in check.check(run, expected_order=expect.get("polygon_order"))]
    made = summary.summary(run, write=False)
    tol = made["tolerance"]
    if "converged" in expect:
        results.append((made["converged"] == expect["converged"],
                        f"converged={made['converged']} (largest final error "
                        f"{_num(made['final_max_error'])}, tolerance {tol:g})"))
    if "polygon_order" in expect:
        results.append((made["polygon_order"] == expect["polygon_order"],
                        f"polygon of order {made['polygon_order']} (expected {expect['polygon_order']})"))
    if "max_elections" in expect:
        results.append((made["elections"] <= expect["max_elections"],
                        f"{made['elections']} terms had a leader (at most {expect['max_elections']})"))
    events = run.events
    if expect.get("elections_only_after_faults"):
        allowed = 1 + _leader_losses(events)
        results.append((made["elections"] <= allowed,
                        f"{_count(made['elections'], 'election')}, at most {allowed} allowed: the first, and "
                        f"one per leader loss or hand-over ({allowed - 1})"))
    traj = run.committed
    rows = traj.rows()
    killed = _killed_for_good(events)
    if expect.get("killed_agents_frozen"):
        results += [_frozen(agent, frame, traj.frames) for agent, frame in killed.items()] or [
            (False, "no agent was killed")]
    if expect.get("survivors_converged"):
        last = traj.frames[max(traj.frames)].values() if traj.frames else []
        errors = [e for r in last if r.agent not in killed and math.isfinite(e := r.number("error"))]
        worst = max(errors, default=math.inf)
        results.append((worst < tol, f"agents never killed end within {tol:g} of their goals (largest error {worst:.4f})"))
    if expect.get("goals_fixed"):
        goals = defaultdict(set)
        for r in rows:
            goals[r.agent].add((r.goal_x, r.goal_y))
        moved = sorted(a for a, g in goals.items() if len(g) > 1)
        results.append((not moved, f"goals never change (agents whose goal moved: {moved or 'none'})"))
    if expect.get("errors_non_increasing"):
        results.append(_non_increasing(rows))
    for kind in expect.get("events", []):
        results.append((any(e.type == kind for e in events), f"an event of type {kind!r} was recorded"))
    return results


def _num(value) -> str:
    return "none" if value is None else f"{value:.4f}"


def _leader_losses(events: list[Event]) -> int:
    """Faults and hand-overs that take away the leader of the moment."""
    leader, losses, handovers = None, 0, set()
    for e in events:
        if e.type == "leader":
            leader = e.node
        elif e.type == "simulate failure" and e.node == leader:
            losses += 1
        elif e.type in ("transfer", "partition", "leave"):
            handovers.add((e.type, e.frame))  # the supervisor and the node both record it
    return losses + len(handovers)


def _killed_for_good(events: list[Event]) -> dict[int, int]:
    """Agents whose process was killed (or paused) and never brought back: agent -> frame."""
    killed: dict[int, int] = {}
    for e in events:
        if e.type == "simulate failure" and e.node is not None and e.frame is not None:
            killed.setdefault(e.node, e.frame)
        elif e.type == "simulate recovery" and e.node is not None:
            killed.pop(e.node, None)
    return killed


GRACE_FRAMES = 5  # inputs already in flight when the process died may still land


def _frozen(agent: int, kill_frame: int, frames: dict[int, dict[int, PositionRow]]) -> tuple[bool, str]:
    track = [(f, (frames[f][agent].x, frames[f][agent].y)) for f in sorted(frames)
             if f >= kill_frame and agent in frames[f]]
    if not track:
        return False, f"agent {agent}: no positions after its kill at frame {kill_frame}"
    still_from = track[-1][0]
    for f, pos in reversed(track):
        if pos != track[-1][1]:
            break
        still_from = f
    ok = still_from - kill_frame <= GRACE_FRAMES
    return ok, f"agent {agent} killed at frame {kill_frame} stands still from frame {still_from} to the end"


def _non_increasing(rows: list[PositionRow]) -> tuple[bool, str]:
    """rows: the trajectory's, frame by frame."""
    worst = 0.0
    prev: dict[int, tuple] = {}
    for r in rows:
        err = r.number("error")
        if not math.isfinite(err):
            continue
        goal = (r.goal_x, r.goal_y)
        if r.agent in prev and prev[r.agent][1] == goal:
            worst = max(worst, err - prev[r.agent][0])
        prev[r.agent] = (err, goal)
    return worst <= 1e-12, f"errors never grow while goals stay put (largest growth {worst:.2e})"


def _count(n: int, one: str, many: str | None = None) -> str:
    """1 election, 2 elections, 0 leader losses."""
    return f"{n} {one if n == 1 else (many or one + 's')}"
