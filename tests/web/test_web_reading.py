"""What the web view reads: a CSV file as another process appends to it
(whole lines only, a rewritten file read again), the lanes of roles, and
a replay's clock joining frames to times."""

from __future__ import annotations

import os

from cluster.record.raft_timeline import Segment
from cluster.web.lanes import Lanes, role_of_row
from cluster.web.replay import _clock, _lanes
from cluster.web.tail import CsvTail


def test_a_tail_gives_whole_lines_once_and_waits_for_a_line_being_written(tmp_path):
    path = tmp_path / "events.csv"
    tail = CsvTail(path)
    assert tail.read() == []  # not there yet
    path.write_text("a,b\n1,2\n3,")
    assert tail.read() == [{"a": "1", "b": "2"}]
    assert tail.read() == []
    with open(path, "a") as f:
        f.write("4\n5,6\n")
    assert tail.read() == [{"a": "3", "b": "4"}, {"a": "5", "b": "6"}]


def test_a_tail_reads_a_replaced_file_from_its_start(tmp_path):
    path = tmp_path / "events.csv"
    path.write_text("a,b\n1,2\n3,4\n")
    tail = CsvTail(path)
    assert len(tail.read()) == 2
    replacement = tmp_path / "merged.csv"
    replacement.write_text("a,b\n9,9\n")
    os.replace(replacement, path)  # what the merge at a run's end does
    assert tail.read() == [{"a": "9", "b": "9"}]


def test_a_tail_told_to_skip_starts_near_the_end_with_the_header(tmp_path):
    path = tmp_path / "positions.csv"
    path.write_text("frame,x\n" + "".join(f"{i},{i / 2}\n" for i in range(5000)))
    rows = CsvTail(path, last_bytes=64).read()
    assert 0 < len(rows) < 20 and rows[-1] == {"frame": "4999", "x": "2499.5"}
    assert all(set(r) == {"frame", "x"} for r in rows)


def test_a_lane_grows_its_segment_while_the_role_and_term_stay():
    lanes = Lanes()
    for t, role, term in ((0, "follower", 1), (1, "follower", 1), (2, "candidate", 2), (3, "leader", 2)):
        lanes.note(0, t, role, term)
    assert lanes.as_json() == {"0": [[0, 2, "follower", 1], [2, 3, "candidate", 2], [3, 3, "leader", 2]]}
    assert lanes.at(0, 2.5) == ("candidate", 2) and lanes.at(0, -1) is None


def test_a_row_names_its_lane_role_from_the_process_first():
    assert role_of_row({"state": "exited", "role": None}) == "down"
    assert role_of_row({"state": "stopped"}) == "paused"
    assert role_of_row({"state": "running", "role": "follower", "membership": "learner"}) == "learner"
    assert role_of_row({"state": "running", "role": None}) == "silent"
    assert role_of_row({"state": "running", "role": "pre-candidate"}) == "pre-candidate"


def test_a_replay_draws_the_timelines_gaps_as_down():
    segments = {0: [Segment(0.0, 2.0, "leader", 1), Segment(3.0, 5.0, "follower", 2)],
                1: [Segment(0.2, 4.0, "follower", 1)]}
    lanes = _lanes(segments, end=6.0).as_json()
    assert lanes["0"] == [[0.0, 2.0, "leader", 1], [2.0, 3.0, "down", 1], [3.0, 5.0, "follower", 2],
                          [5.0, 6.0, "down", 2]]
    assert lanes["1"] == [[0.2, 4.0, "follower", 1], [4.0, 6.0, "down", 1]]


def test_the_clock_stays_flat_while_no_frame_is_made():
    rows = [{"t": t, "frame": f} for t, f in ((0.0, 0), (0.3, 0), (5.0, 50), (5.4, 50), (5.6, 50), (9.0, 84),
                                                (9.1, 12))]  # the last: a restarted node's first row
    assert _clock(rows) == [[0.0, 0], [0.3, 0], [5.0, 50], [5.6, 50], [9.0, 84]]
