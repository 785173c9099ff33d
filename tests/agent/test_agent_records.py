"""A node's CSV files (rafting/records.py CsvLog) hold every row written as
soon as the call returns -- a SIGKILL right after loses none -- and a node
that restarts appends after the last complete row."""

from __future__ import annotations

import math

from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, CsvLog, read_applied, read_positions


def test_rows_are_in_the_file_when_write_many_returns_and_a_restart_appends(tmp_path):
    path = tmp_path / "positions.csv"
    log = CsvLog(path, POSITION_FIELDS)
    log.write_many([(1, 7, 0.1, -0.2, 0.7071067811865476, math.nan, 1e-300)])
    # Not closed: what another process (or a reader after a SIGKILL) sees.
    assert path.read_text() == "frame,agent,x,y,goal_x,goal_y,error\n1,7,0.1,-0.2,0.7071067811865476,nan,1e-300\n"
    log.write_many([(2, 7, 0.3, 0.4, 0.5, 0.6, 0.7), (2, 8, 1.0, 2.0, 3.0, 4.0, 5.0)])
    assert [(r.frame, r.agent) for r in read_positions(path)] == [(1, 7), (2, 7), (2, 8)]
    # A killed process; the next one appends after the last complete row.
    again = CsvLog(path, POSITION_FIELDS)
    assert again.last_key() == 2
    again.write_many([(3, 7, 0.0, 0.0, 0.0, 0.0, 0.0)])
    assert [r.frame for r in read_positions(path)] == [1, 2, 2, 3]
    log.close()
    again.close()


def test_applied_rows_read_back_as_written(tmp_path):
    log = CsvLog(tmp_path / "applied.csv", APPLIED_FIELDS)
    log.write_many([(1, 1, "config", "4ec00f188c85ff3f"), (2, 1, "init", "6f416d1390ac1820")])
    assert [(r.index, r.term, r.kind, r.digest) for r in read_applied(tmp_path / "applied.csv")] == \
        [(1, 1, "config", "4ec00f188c85ff3f"), (2, 1, "init", "6f416d1390ac1820")]
    log.close()
