"""One run record: the rows of rafting/records defined once, a run read
once (cluster/record/run.py), and check's verdicts read as they are (cluster/record/check.py)."""

from __future__ import annotations

import collections
import math

import pytest

from cluster import scenario

from cluster.record import check

from cluster.record import report
from cluster.record.run import Run
from rafting import records
from rafting.formation import FormationSettings, Swarm, init_command
from rafting.records import (
    APPLIED_FIELDS, EVENT_FIELDS, POSITION_FIELDS, AppliedRow, CsvLog, EventLog, PositionRow,
)
from tests.cluster.synthetic import build_run, failover_events, write_positions


@pytest.fixture
def run(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=40)
    failover_events(run)
    return run


# --- the rows ---------------------------------------------------------------------------------


def test_the_csv_columns_are_the_row_types_fields():
    assert POSITION_FIELDS == ("frame", "agent", "x", "y", "goal_x", "goal_y", "error") == PositionRow._fields
    assert APPLIED_FIELDS == ("index", "term", "kind", "digest")
    assert AppliedRow.parse(dict(zip(APPLIED_FIELDS, ("7", "2", "step", "ab12")))) == AppliedRow(7, 2, "step", "ab12")
    assert EVENT_FIELDS == ("time_s", "wall_time", "frame", "type", "node", "address", "term", "detail")


def test_a_swarms_row_read_back_names_its_columns_and_keeps_every_bit(tmp_path):
    settings = FormationSettings(law="consensus")
    swarm = Swarm(settings)
    assert swarm.apply(init_command(range(4), settings=settings))
    assert swarm.apply(swarm.next_step_command())
    written = swarm.rows()
    log = CsvLog(tmp_path / "positions.csv", POSITION_FIELDS)
    log.write_many(written)
    log.close()
    read = list(records.read_positions(tmp_path / "positions.csv"))
    assert [(r.frame, r.agent) for r in read] == [(w[0], w[1]) for w in written]
    for row, w in zip(read, written):
        assert row.numbers == tuple(w[2:])  # floats written as repr come back bit for bit
        assert (row.number("x"), row.number("error")) == (w[2], w[6])


def test_an_agent_outside_the_formation_compares_equal_to_itself_as_text():
    row = PositionRow.parse({"frame": "3", "agent": "1", "x": "0.5", "y": "1e-17", "goal_x": "nan",
                             "goal_y": "nan", "error": "nan"})
    again = PositionRow.parse(dict(zip(POSITION_FIELDS, row)))
    assert row == again and math.isnan(row.number("error"))  # NaN != NaN as a float, not as text
    assert PositionRow.parse({"frame": "x", "agent": "1"}) is None


def test_an_event_the_log_writes_reads_back_as_the_same_event(tmp_path):
    log = EventLog(tmp_path / "events.csv")
    log.write("leader", 12, 2, "127.0.0.1:4323", 4, "won, with a comma")
    log.write("exit", None, None, "", None)
    log.close()
    first, second = records.read_events(tmp_path / "events.csv", source=2)
    assert (first.frame, first.type, first.node, first.term, first.detail, first.source) == (
        12, "leader", 2, 4, "won, with a comma", 2)
    assert (second.frame, second.node, second.term) == (None, None, None)
    lines = (tmp_path / "events.csv").read_text().splitlines()
    # Event.row is the file's format (time_s aside: the origin read back is rounded to the microsecond)
    assert lines[2].split(",")[1:] == [str(v) for v in second.row(first.wall_time)][1:]


# --- one reading ---------------------------------------------------------------------------------


def count_reads(monkeypatch) -> collections.Counter:
    reads: collections.Counter = collections.Counter()
    real = records.read_rows

    def counting(path, torn=None):
        reads[str(path)] += 1
        return real(path, torn)

    monkeypatch.setattr("rafting.records.rows.read_rows", counting)  # what read_events and the rest call
    monkeypatch.setattr("cluster.record.trajectory.read_rows", counting)  # what a node view is read with
    return reads


def test_finishing_checking_and_judging_a_run_read_each_file_once(run, monkeypatch):
    reads = count_reads(monkeypatch)
    loaded = Run.load(run.path)
    report.finish(loaded)
    assert check.passed(check.check(loaded))
    scn = scenario.Scenario(name="x", description="", frames=40, settings=loaded.settings(),
                            expect={"goals_fixed": True, "max_elections": 3, "events": ["simulate failure"]})
    judged = scenario.judge(scn, loaded)
    assert len(judged) == 16 and all(ok for ok, _ in judged), judged
    report.events_table(loaded)
    assert reads and max(reads.values()) == 1, reads
    assert sum(1 for p in reads if p.endswith("positions.csv")) == 3  # the nodes'; the run's is written, not read


def test_a_run_dir_given_instead_of_a_run_is_read_afresh(run):
    before = check.check(run)
    write_positions(run, 2, [r for r in records.read_positions(run.node_dir(1) / "positions.csv") if r.frame != 20])
    after = check.check(run)
    assert check.passed(before) and not check.passed(after)


# --- verdicts ------------------------------------------------------------------------------------


def test_check_gives_one_named_verdict_per_property(run):
    verdicts = check.check(run)
    assert [v.name for v in verdicts] == [
        "frames contiguous", "each agent once per frame", "node 0 positions equal the run's",
        "node 1 positions equal the run's", "node 2 positions equal the run's", "applied entries agree",
        "no index missing", "no frame missing", "members caught up", "no unplanned exit", "one leader per term",
        "trajectory replay", "final polygon"]
    assert all(v.line == f"[ok]   {v.detail}" for v in verdicts if v.ok and not v.skipped)


def test_a_scenario_reads_check_verdicts_not_their_printed_lines(run, monkeypatch):
    made = [check.Verdict("a", True, "held"), check.Verdict("b", False, "[FAIL] broke"),
            check.Verdict("c", True, "nothing to judge", skipped=True)]
    monkeypatch.setattr(check, "check", lambda run, expected_order=None: made)
    scn = scenario.Scenario(name="x", description="", frames=40, settings=run.settings())
    assert scenario.judge(scn, run)[:3] == [(True, "held"), (False, "[FAIL] broke"), (True, "(skipped) nothing to judge")]
    assert check.format_verdict(made).splitlines() == [
        "[ok]   held", "[FAIL] [FAIL] broke", "[skip] nothing to judge", "FAIL: see the lines above"]


def test_check_json_carries_each_verdicts_fields(run):
    verdicts = check.check(run)
    props = check.as_json(run, verdicts)["properties"]
    assert [(p["result"], p["what"], p["name"]) for p in props] == [(v.result, v.detail, v.name) for v in verdicts]
