"""cluster/record/check.py: the verdict on a run, passing and with each kind of defect."""

from __future__ import annotations

import pytest

from cluster.record import report
from cluster.record.check import check, format_verdict
from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, read_rows
from tests.cluster.synthetic import (
    build_run, failover_events, line, printed, write_applied, write_csv, write_events, write_positions,
)


@pytest.fixture
def run(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=80)
    failover_events(run)
    return run


def rows_of(path, fields=POSITION_FIELDS):
    return [[r[f] for f in fields] for r in read_rows(path)]



def test_a_clean_run_passes_every_check(run):
    report.finish(run)
    ok, lines = printed(run, expected_order=3)
    assert ok, "\n".join(lines)
    assert len(lines) == 13 and all(x.startswith("[ok]") for x in lines)
    assert "frames 0..80 contiguous in positions.csv (81 frames)" in lines[0]
    assert "regular, order 3, expected 3" in line(lines, "final polygon")
    assert format_verdict(check(run, expected_order=3)).endswith("PASS: the run is safe and consistent\n")


def test_check_works_before_the_trajectory_is_written(run):
    ok, lines = printed(run)
    assert ok and "the nodes' positions merged" in lines[0]


def test_a_gap_in_the_frames_fails(run):
    for node in run.node_ids():
        rows = rows_of(run.node_dir(node) / "positions.csv")
        write_positions(run, node, [r for r in rows if r[0] not in ("40", "41", "42")])
    report.committed_trajectory(run)
    ok, lines = printed(run)
    assert not ok
    assert line(lines, "contiguous").startswith("[FAIL]") and "3 missing (40-42)" in line(lines, "contiguous")


def test_an_agent_twice_in_a_frame_fails(run):
    report.committed_trajectory(run)
    rows = rows_of(run.positions_file)
    rows.insert(10, rows[9])
    write_csv(run.positions_file, POSITION_FIELDS, rows)
    ok, lines = printed(run)
    assert not ok and "[FAIL] each agent once per frame" in line(lines, "once per frame")


def test_a_node_that_disagrees_on_a_position_fails(run):
    rows = rows_of(run.node_dir(2) / "positions.csv")
    rows[50 * 3][3] = "0.25"  # node 2's y of agent 0 at frame 50
    write_positions(run, 2, rows)
    report.finish(run)
    ok, lines = printed(run)
    assert not ok
    assert line(lines, "node 2's").startswith("[FAIL]") and "1 frame(s) differ (50)" in line(lines, "node 2's")
    assert line(lines, "node 1's").startswith("[ok]")
    assert report.summary(run, write=False)["disagreements"] == 1


def test_a_node_that_applied_something_else_at_an_index_fails(run):
    rows = rows_of(run.node_dir(1) / "applied.csv", APPLIED_FIELDS)
    rows[20][3] = "0123456789abcdef"
    write_applied(run, 1, rows)
    ok, lines = printed(run)
    assert not ok
    assert "[FAIL] every node's applied.csv agrees" in line(lines, "applied.csv agrees")
    assert "index 21" in line(lines, "applied.csv agrees")


def test_two_leaders_in_one_term_fail(run):
    write_events(run, 2, [(4.76, 35, "candidate", 2, 2), (4.77, 35, "leader", 2, 2)])
    ok, lines = printed(run)
    assert not ok and "term 2 had leaders [1, 2]" in line(lines, "one leader per term")


def test_an_unconverged_run_is_not_judged_on_its_polygon(tmp_path):
    run, _, _ = build_run(tmp_path / "run", frames=5)
    ok, lines = printed(run)
    assert ok and line(lines, "final polygon").startswith("[skip]")


def test_the_wrong_polygon_order_fails(run):
    ok, lines = printed(run, expected_order=4)
    assert not ok and "3 agents in the formation, expected 4" in line(lines, "final polygon")


def test_a_converged_swarm_off_its_polygon_fails(run):
    # Every node (so the run) ends with agent 0 shifted a little; goals and errors still claim convergence.
    for node in run.node_ids():
        rows = rows_of(run.node_dir(node) / "positions.csv")
        rows[-3][2] = repr(float(rows[-3][2]) + 0.2)
        write_positions(run, node, rows)
    ok, lines = printed(run)
    assert not ok and "circumradius off" in line(lines, "final polygon")


def test_a_learner_that_wrote_its_own_agents_rows_alone_passes_and_is_still_compared(run):
    """A learner writes only its own agent's row of each frame (rafting/agent/machine.py
    `_write_frame`); those rows are still held to the run's."""
    rows = rows_of(run.node_dir(2) / "positions.csv")
    write_positions(run, 2, [r for r in rows if r[1] == "2"])
    report.finish(run)
    ok, lines = printed(run, expected_order=3)
    assert ok, "\n".join(lines)
    assert report.summary(run, write=False)["disagreements"] == 0

    own = [r for r in rows if r[1] == "2"]
    own[40][3] = "0.25"  # its own y at frame 40
    write_positions(run, 2, own)
    report.finish(run)
    ok, lines = printed(run)
    assert not ok and "1 frame(s) differ (40)" in line(lines, "node 2's")


# --- issue 16 item 6: a torn record line is no disagreement --------------------------------


def _glue(path, line: int, torn: str, lost: int = 0) -> str:
    """Glue `torn` in front of `path`'s line `line` (1 is the header), the
    `lost` lines before it gone: what a node left that a full disk stopped
    mid-write and that was restarted before files were repaired on open
    (its next row appended to the torn one).  The glued line."""
    lines = path.read_text().split("\n")
    glued = lines[line - 1] = torn + lines[line - 1]
    del lines[line - 1 - lost:line - 1]
    path.write_text("\n".join(lines))
    return glued


def test_check_names_a_torn_record_line_not_a_disagreement(run):
    """`150,1,s150,1,step,...` was read as node 2 applying something else
    at index 150 ("nodes disagree"): it is a torn line, noted, failing nothing."""
    path = run.node_dir(1) / "applied.csv"
    rows = rows_of(path, APPLIED_FIELDS)
    assert rows[20][0] == "21"
    glued = _glue(path, 22, "21,1,s")  # row 21 torn, row 21 written again after it
    assert glued.startswith("21,1,s21,1,step,")
    report.finish(run)
    ok, lines = printed(run)
    assert ok, "\n".join(lines)
    assert line(lines, "applied.csv agrees").startswith("[ok]") and not any("disagreement(s)" in x for x in lines)
    note = line(lines, "torn line(s)")
    assert note.startswith("[note]") and "node 1: applied.csv line 22" in note and "21,1,s21,1,step," in note
    assert "6 fields where a row has 4" in note
    assert line(lines, "no index missing").startswith("[ok]")
    assert [v.result for v in check(run) if v.name == "torn records"] == ["note"]


def test_a_torn_positions_line_is_noted_and_the_frames_beside_it_may_be_short(run):
    """Node 2's frame 50 lost its last row to the tear, frame 51 its first
    to the glue: neither differs from the run's."""
    path = run.node_dir(2) / "positions.csv"
    first_of_51 = 1 + 51 * 3 + 1  # header, frames 0..50 of three agents, then frame 51's first row
    _glue(path, first_of_51, "50,2,0.12", lost=1)
    report.finish(run)
    ok, lines = printed(run, expected_order=3)
    assert ok, "\n".join(lines)
    assert line(lines, "node 2's").startswith("[ok]")
    assert line(lines, "torn line(s)").startswith("[note]") and "positions.csv" in line(lines, "torn line(s)")
    assert report.summary(run, write=False)["disagreements"] == 0


def test_a_real_divergence_is_still_flagged_beside_a_torn_line(run):
    path = run.node_dir(1) / "applied.csv"
    _glue(path, 22, "21,1,s")
    rows = rows_of(path, APPLIED_FIELDS)
    (at,) = [i for i, r in enumerate(rows) if r[0] == "30"]
    rows[at][3] = "0123456789abcdef"
    write_applied(run, 1, rows)
    ok, lines = printed(run)
    assert not ok
    found = line(lines, "applied.csv agrees")
    assert found.startswith("[FAIL]") and "1 disagreement(s)" in found and "index 30" in found, found
