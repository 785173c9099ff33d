"""Snapshots: an exact round trip, and a restored swarm continues exactly as the original."""

import msgpack
import pytest

from rafting.formation import FormationSettings, SnapshotError, Swarm, formation_command, init_command


def test_round_trip_is_exact_and_continues_identically():
    s = FormationSettings(law="consensus", graph="ring", seed=8)
    a = Swarm(s)
    a.apply(init_command(range(5), settings=s))
    for _ in range(17):
        a.apply(a.next_step_command())
    a.apply(formation_command([0, 2, 3, 4]))
    b = Swarm.restore(a.snapshot())
    assert b.snapshot() == a.snapshot()
    assert (b.frame, b.epoch, b.agents, b.formation, b.settings) == (a.frame, a.epoch, a.agents, a.formation, s)
    assert b.positions.tobytes() == a.positions.tobytes()
    for _ in range(30):
        step = a.next_step_command()
        assert step == b.next_step_command()
        a.apply(step)
        b.apply(step)
    assert b.snapshot() == a.snapshot()


def test_inputs_collected_for_the_open_frame_survive_a_snapshot():
    s = FormationSettings(control="agents", seed=8)
    a = Swarm(s)
    a.apply(init_command(range(3), settings=s))
    a.apply(a.next_input_command(2))
    b = Swarm.restore(a.snapshot())
    assert list(b.pending) == [2]
    close = a.next_close_command()
    a.apply(close)
    b.apply(close)
    assert b.snapshot() == a.snapshot()


def test_an_empty_swarm_round_trips():
    a = Swarm()
    assert Swarm.restore(a.snapshot()).snapshot() == a.snapshot()


@pytest.mark.parametrize("data", [b"", b"junk", msgpack.packb({"v": 2}), msgpack.packb({"v": 1}),
                                  msgpack.packb([1, 2, 3])])
def test_a_corrupt_snapshot_is_refused_with_a_clear_error(data):
    with pytest.raises(SnapshotError, match="snapshot"):
        Swarm.restore(data)


def test_a_truncated_snapshot_is_refused():
    a = Swarm()
    a.apply(init_command(range(3)))
    snap = a.snapshot()
    for cut in range(0, len(snap) - 1, 7):
        with pytest.raises(SnapshotError):
            Swarm.restore(snap[:cut])
