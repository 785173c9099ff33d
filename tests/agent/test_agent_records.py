"""A node's CSV files (rafting/records.py CsvLog) hold every row written as
soon as the call returns -- a SIGKILL right after loses none -- and a node
that restarts appends after the last complete row."""

from __future__ import annotations

import math

from rafting.records import APPLIED_FIELDS, POSITION_FIELDS, CsvLog, NumberLog, read_applied, read_positions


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


def test_a_number_log_writes_the_bytes_the_csv_module_writes(tmp_path):
    """positions.csv is written by NumberLog's one %-format a row (a voter
    writes every agent each frame): the file must stay byte for byte what
    csv.writer made of the same rows -- floats at full precision, NaN and
    infinities, negative zero, subnormals, numpy scalars, big integers."""
    import numpy as np

    values = [0.1, -0.2, 1 / 3, math.nan, math.inf, -math.inf, -0.0, 5e-324, 1e300, 12345678901234567890,
              np.float64(0.7071067811865476), np.int64(-3), 2.0]
    rows = [(n, n % 5, *(values[(n + k) % len(values)] for k in range(5))) for n in range(40)]
    rows.append([7, 8, 0.5, 0.25, 0.125, 1.0, 2.0])  # a list, not a tuple
    fast = NumberLog(tmp_path / "fast.csv", POSITION_FIELDS)
    slow = CsvLog(tmp_path / "slow.csv", POSITION_FIELDS)
    fast.write_many(rows[:10])
    fast.write_many(rows[10:])
    slow.write_many(rows)
    assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "slow.csv").read_bytes()
    assert len(list(read_positions(tmp_path / "fast.csv"))) == len(rows)
    fast.close()
    slow.close()
