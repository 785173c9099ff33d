"""A run's failure table held against its faults (cluster/record/failures.py):
a `failure` row is explained by a kill, a pause or a crash of that node
that no sign of life has ended; any other is a row a healthy run must not
have."""

from __future__ import annotations

from cluster.record import report
from cluster.record.failures import judge
from rafting.records import Event

from tests.cluster.synthetic import T0, build_run, failover_events


def ev(t: float, kind: str, node: int | None, source: int | None = None, detail: str = "") -> Event:
    return Event(T0 + t, 0, kind, node, "", 1, detail, source)


def test_a_kill_is_detected_by_the_first_failure_row_after_it_and_the_next_are_repeats():
    table = judge([
        ev(1.0, "simulate failure", 3, detail="SIGKILL"),
        ev(1.02, "exit", 3, detail="killed by SIGKILL"),
        ev(1.2, "failure", 3, source=0),
        ev(2.0, "failure", 3, source=1),  # the next leader finds it dead too
    ])
    (d,) = table.detections
    assert d.fault.type == "simulate failure" and d.row.source == 0 and d.repeats == 1
    assert abs(d.delay_s - 0.2) < 1e-6 and table.unexplained == []


def test_a_failure_row_of_a_node_nothing_happened_to_is_unexplained():
    table = judge([ev(0.5, "failure", 4, source=0, detail="silent for 1 s (a learner)"), ev(0.9, "recovery", 4, 0)])
    assert [(e.node, e.detail) for e in table.unexplained] == [(4, "silent for 1 s (a learner)")]
    assert table.detections == []


def test_signs_of_life_end_the_fault_but_a_term_killed_nodes_own_stop_row_does_not():
    table = judge([
        ev(1.0, "simulate failure", 2, detail="SIGTERM"),
        ev(1.01, "stop", 2, source=2, detail="exit code 0"),  # its last words
        ev(1.2, "failure", 2, source=0),
        ev(3.0, "simulate recovery", 2, detail="restarted"),
        ev(3.1, "start", 2, source=2),
        ev(5.0, "failure", 2, source=0),  # nothing happened to it since its restart
    ])
    assert [d.delay_s is not None for d in table.detections] == [True]
    assert [e.wall_time - T0 for e in table.unexplained] == [5.0]


def test_a_crash_the_supervisor_did_not_cause_explains_its_failure_row_a_stop_at_the_end_does_not():
    table = judge([
        ev(1.0, "exit", 1, detail="exit status 4: disk full"),
        ev(1.2, "failure", 1, source=0),
        ev(9.0, "exit", 2, detail="exit status 0 (stopped by the supervisor)"),
        ev(9.2, "failure", 2, source=0),
    ])
    assert [(d.fault.node, d.row is not None) for d in table.detections] == [(1, True)]
    assert [e.node for e in table.unexplained] == [2]


def test_a_pause_that_ends_before_any_row_is_a_detection_without_one():
    table = judge([ev(1.0, "simulate failure", 2, detail="SIGSTOP"), ev(1.05, "simulate recovery", 2,
                                                                         detail="SIGCONT")])
    (d,) = table.detections
    assert d.row is None and d.delay_s is None


def test_the_synthetic_failover_story_is_all_explained(tmp_path):
    run, _, _ = build_run(tmp_path / "run", agents=3, frames=80)
    failover_events(run)
    table = judge(report.collect_events(run))
    assert table.unexplained == []
    (d,) = table.detections
    assert d.fault.node == 0 and abs(d.delay_s - 0.45) < 1e-6
