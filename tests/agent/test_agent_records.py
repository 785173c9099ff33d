"""A node's CSV files (rafting/records CsvLog) hold every row written as
soon as the call returns -- a SIGKILL right after loses none -- and a node
that restarts appends after the last complete row, once it has cut off a
torn last line (a write a full disk cut short: issue 16 item 6)."""

from __future__ import annotations

import csv
import errno
import logging
import math

import pytest

from rafting.records import (
    APPLIED_FIELDS, POSITION_FIELDS, CsvLog, EventLog, NumberLog, RecordError, read_applied, read_events,
    read_positions, read_rows,
)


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


# --- issue 16 item 6: a full disk must not corrupt the records -------------------------------


def test_a_torn_last_line_of_applied_csv_is_cut_before_the_next_row_is_appended(tmp_path, caplog):
    """A node whose disk filled mid-write left `150,1,s`; restarted, it
    appended the next row to it (`150,1,s150,1,step,...`), which read back
    as a different entry at index 150."""
    path = tmp_path / "applied.csv"
    log = CsvLog(path, APPLIED_FIELDS)
    log.write_many([(148, 1, "step", "aa"), (149, 1, "step", "bb")])
    log.close()
    with open(path, "a") as f:
        f.write("150,1,s")  # the write the full disk cut short
    with caplog.at_level(logging.WARNING, logger="rafting.records"):
        again = CsvLog(path, APPLIED_FIELDS)
    assert again.last_key() == 149
    again.write_many([(150, 1, "step", "cc")])
    again.close()
    assert path.read_text() == "index,term,kind,digest\n148,1,step,aa\n149,1,step,bb\n150,1,step,cc\n"
    (cut,) = [r.getMessage() for r in caplog.records if "torn" in r.getMessage()]
    assert "applied.csv" in cut and "'150,1,s'" in cut and "no newline" in cut, cut


@pytest.mark.parametrize("name", ["applied.csv", "positions.csv", "events.csv"])
def test_every_record_file_a_node_appends_to_is_repaired_on_open(tmp_path, name):
    path = tmp_path / name
    if name == "events.csv":
        log = EventLog(path)
        log.write("start", 0, 1, "127.0.0.1:4322", 0, "pid 7")
        again_ = lambda: EventLog(path)  # noqa: E731
        more = lambda lg: lg.write("leader", 3, 1, "127.0.0.1:4322", 2)  # noqa: E731
        torn = "1.000000,17000"
    else:
        cls, columns = (CsvLog, APPLIED_FIELDS) if name == "applied.csv" else (NumberLog, POSITION_FIELDS)
        first, second = ((1, 1, "init", "aa"), (2, 1, "step", "bb")) if name == "applied.csv" else \
            ((1, 0, 0.5, 0.25, 1.0, 0.0, 0.5), (2, 0, 0.75, 0.125, 1.0, 0.0, 0.25))
        log = cls(path, columns)
        log.write_many([first])
        again_ = lambda: cls(path, columns)  # noqa: E731
        more = lambda lg: lg.write_many([second])  # noqa: E731
        torn = "2,0,0.7"
    log.close()
    with open(path, "a") as f:
        f.write(torn)
    again = again_()
    more(again)
    again.close()
    found = []
    rows = list(read_rows(path, found))
    assert len(rows) == 2 and not found, (path.read_text(), found)
    assert path.read_text().endswith("\n") and path.read_text().count("\n") == 3  # header and two rows


def test_a_last_line_glued_to_a_torn_one_by_an_earlier_restart_is_cut(tmp_path, caplog):
    """Files written before the repair existed may end in a glued line: it
    has its newline, but it is no row (six fields where a row has four)."""
    path = tmp_path / "applied.csv"
    path.write_text("index,term,kind,digest\n149,1,step,bb\n150,1,s150,1,step,cc\n")
    with caplog.at_level(logging.WARNING, logger="rafting.records"):
        again = CsvLog(path, APPLIED_FIELDS)
    assert again.last_key() == 149
    again.close()
    assert path.read_text() == "index,term,kind,digest\n149,1,step,bb\n"
    assert any("6 fields where a row has 4" in r.getMessage() for r in caplog.records), caplog.text


def test_a_torn_header_is_cut_and_written_again(tmp_path):
    path = tmp_path / "applied.csv"
    path.write_text("index,te")
    CsvLog(path, APPLIED_FIELDS).close()
    assert path.read_text() == "index,term,kind,digest\n"


def test_a_write_the_disk_refuses_raises_record_error_and_the_file_refuses_the_rest(tmp_path, caplog):
    """/dev/full answers every write with ENOSPC, as a full disk does: the
    failure is a RecordError (the node stops on it, like on a failed log
    write), later writes are refused, and close() never raises."""
    log = CsvLog(tmp_path / "applied.csv", APPLIED_FIELDS)
    log._file.close()
    log._file = open("/dev/full", "a", encoding="utf-8", newline="")
    log._writer = csv.writer(log._file, lineterminator="\n")
    with pytest.raises(RecordError) as raised:
        log.write_many([(1, 1, "init", "aa")])
    assert isinstance(raised.value.__cause__, OSError) and raised.value.__cause__.errno == errno.ENOSPC
    assert "No space left on device" in str(raised.value)
    with pytest.raises(RecordError, match="refused after an earlier failure"):
        log.write((2, 1, "step", "bb"))
    with caplog.at_level(logging.WARNING, logger="rafting.records"):
        log.close()  # its buffer still holds the row: the flush fails again, and is only logged


def test_read_rows_lists_the_torn_lines_it_skips(tmp_path):
    path = tmp_path / "applied.csv"
    path.write_text("index,term,kind,digest\n149,1,step,bb\n150,1,s150,1,step,cc\n151,1,step,dd\n152,1,st")
    torn = []
    assert [r["index"] for r in read_rows(path, torn)] == ["149", "151"]
    assert [(t.line, t.after, t.why) for t in torn] == [
        (3, 1, "6 fields where a row has 4"), (5, 2, "no newline at its end: its write was cut short")]
    assert "150,1,s150,1,step,cc" in torn[0].describe()
    assert read_events(tmp_path / "nothing.csv") == []


def test_a_status_file_is_written_over_in_place_when_the_disk_has_no_room_for_a_new_one(tmp_path, monkeypatch):
    """A full disk has no block for status.json's new copy, but the old file
    has its blocks: the reason a node stopped is written over it -- whole if
    it fits, else the short form -- never a half of either."""
    from rafting import records

    path = tmp_path / "status.json"
    records.write_whole(path, "x" * 5000)  # two 4 KB blocks on most disks
    def full(*args):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr("rafting.records.files.write_whole", full)  # what write_whole_or_over calls
    room = max(5000, path.stat().st_blocks * 512)
    assert records.write_whole_or_over(path, '{"stopped": "disk full"}', "{}") == "over"
    assert path.read_text() == '{"stopped": "disk full"}'
    assert records.write_whole_or_over(path, "y" * (room + 1), '{"why": "disk full"}') == "short"
    assert path.read_text() == '{"why": "disk full"}'
    path.unlink()
    with pytest.raises(OSError, match="No space left"):
        records.write_whole_or_over(path, "{}", "{}")
