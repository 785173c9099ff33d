"""Swarm.apply: stale, duplicate and malformed entries are ignored, never fatal (DESIGN: reliability)."""

import math

import msgpack
import numpy as np
import pytest

from rafting.formation import (
    FormationSettings,
    Swarm,
    WireError,
    add_agent_command,
    close_command,
    decode,
    formation_command,
    init_command,
    input_command,
    remove_agent_command,
    step_command,
)


def started(n=3, **kw):
    s = FormationSettings(seed=6, **kw)
    swarm = Swarm(s)
    assert swarm.apply(init_command(range(n), settings=s))
    return swarm


def test_same_commands_in_the_same_order_give_identical_bytes_on_every_node():
    settings = FormationSettings(law="consensus", seed=6)
    leader, *followers = [Swarm(settings) for _ in range(3)]
    log = []

    def commit(entry):
        log.append(entry)
        leader.apply(entry)

    commit(init_command(range(4), settings=settings))
    for f in range(1, 61):
        if f == 20:
            commit(formation_command([1, 2, 3]))
        if f == 40:
            commit(add_agent_command(4, (3.0, 3.0)))
        if f == 50:
            commit(remove_agent_command(0))
        commit(leader.next_step_command())
    assert leader.frame == 60
    for node in followers:
        for entry in log:
            node.apply(entry)
    assert len({n.snapshot() for n in (leader, *followers)}) == 1
    assert len({n.digest() for n in (leader, *followers)}) == 1


def test_a_step_applied_twice_after_a_leader_change_is_ignored():
    swarm = started()
    step = swarm.next_step_command()
    assert swarm.apply(step).applied
    before = swarm.snapshot()
    out = swarm.apply(step)  # the new leader re-proposed it; both copies committed
    assert (out.kind, out.applied) == ("step", False)
    assert "stale frame 1" in out.reason
    assert swarm.snapshot() == before and swarm.frame == 1


def test_a_step_that_skips_a_frame_is_ignored():
    swarm = started()
    out = swarm.apply(step_command(2, swarm.epoch, swarm.control_inputs()))
    assert not out.applied and "future frame 2" in out.reason and swarm.frame == 0


def test_a_step_computed_before_a_formation_change_is_stale():
    swarm = started(4)
    step = swarm.next_step_command()  # computed for the square
    assert swarm.apply(formation_command([1, 2, 3]))
    out = swarm.apply(step)
    assert not out.applied and "stale epoch" in out.reason and swarm.frame == 0
    assert swarm.apply(swarm.next_step_command())  # recomputed for the triangle
    assert swarm.frame == 1


def test_a_repeated_init_or_formation_change_is_ignored():
    swarm = started(4)
    assert not swarm.apply(init_command(range(4), settings=swarm.settings))
    assert swarm.apply(formation_command([0, 1, 2]))
    epoch = swarm.epoch
    out = swarm.apply(formation_command([0, 1, 2]))
    assert not out.applied and out.reason == "unchanged" and swarm.epoch == epoch


def test_steps_before_init_and_under_the_wrong_control_are_ignored():
    swarm = Swarm(FormationSettings())
    assert "not initialized" in swarm.apply(step_command(1, 0, np.zeros((3, 2)))).reason
    swarm = started()
    assert "not used under leader control" in swarm.apply(close_command(1, swarm.epoch)).reason
    swarm = started(control="agents")
    assert "not used under agents control" in swarm.apply(step_command(1, swarm.epoch, np.zeros((3, 2)))).reason


def test_a_step_for_the_wrong_number_of_agents_is_ignored():
    swarm = started()
    out = swarm.apply(step_command(1, swarm.epoch, np.zeros((2, 2))))
    assert not out.applied and swarm.frame == 0


GARBAGE = [
    b"", b"\x00", b"\xff" * 7, b"\xc1", b"\x91", b"\xdd\xff\xff\xff\xff",  # truncated / reserved / huge array header
    msgpack.packb(None), msgpack.packb({"step": 1}), msgpack.packb([]), msgpack.packb([1, 2]),
    msgpack.packb(["fly", 1]), msgpack.packb(["step"]), msgpack.packb(["step", 1, 1]),
    msgpack.packb(["step", True, 1, b"\x00" * 48]), msgpack.packb(["step", -1, 1, b"\x00" * 48]),
    msgpack.packb(["step", 1, 1, b"\x00" * 47]), msgpack.packb(["step", 1, 1, [0.0] * 6]),
    msgpack.packb(["step", 2 ** 64 - 1, 1, b""]), msgpack.packb(["step", 1.0, 1, b"\x00" * 48]),
    msgpack.packb(["step", 1, 1, np.full((3, 2), np.nan).tobytes()]),
    msgpack.packb(["step", 1, 1, np.full((3, 2), np.inf).tobytes()]),
    msgpack.packb(["init", [0, 0], b"\x00" * 32]), msgpack.packb(["init", [1, 0], b"\x00" * 32]),
    msgpack.packb(["init", [], b""]), msgpack.packb(["input", 1, 1, 0, b"\x00" * 8]),
    msgpack.packb(["add", 5, b"\x00" * 16, 1]), msgpack.packb(["formation", "0,1"]),
    msgpack.packb(["remove", "x"]), msgpack.packb([[[[[[[[[[]]]]]]]]]]),
    b"\x91" * 100_000,  # deeply nested arrays
    msgpack.packb(["step", 1, 1, b"\x00" * 48]) + b"trailing",
    msgpack.packb([b"step", 1, 1, b"\x00" * 48]),
]


@pytest.mark.parametrize("data", GARBAGE, ids=range(len(GARBAGE)))
def test_garbage_never_crashes_and_changes_nothing(data):
    swarm = started()
    before = swarm.snapshot()
    out = swarm.apply(data)
    assert not out.applied and out.kind in ("invalid", "step", "init", "add")
    assert swarm.snapshot() == before


def test_random_bytes_and_mutated_entries_never_crash():
    rng = np.random.default_rng(1234)
    swarm = started()
    good = swarm.next_step_command()
    for _ in range(2000):
        if rng.random() < 0.5:
            data = rng.bytes(int(rng.integers(0, 64)))
        else:
            b = bytearray(good)
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
            data = bytes(b)
        before = swarm.frame
        out = swarm.apply(data)
        assert isinstance(out.reason, str)
        assert swarm.frame in (before, before + 1)
    for data in (None, "step", 42, [1, 2]):
        assert swarm.apply(data).kind == "invalid"


def test_helpers_refuse_to_build_what_every_node_would_refuse():
    with pytest.raises(WireError):
        step_command(1, 0, [[math.nan, 0.0]])
    with pytest.raises(WireError):
        init_command([0, 0], [[0, 0], [1, 1]])
    with pytest.raises(WireError):
        input_command(1, 0, -3, [0.0, 0.0])


def test_helpers_round_trip_through_decode():
    assert decode(add_agent_command(3, (0.25, -1.0))).position.tolist() == [0.25, -1.0]
    assert decode(remove_agent_command(3)).agent == 3
    assert decode(formation_command([3, 1])).agents == (1, 3)
    assert decode(init_command([2, 0], [[2.0, 2.0], [0.0, 0.0]])).positions.tolist() == [[0, 0], [2, 2]]
    u = np.array([[0.1, 1e-300], [-0.0, 5e300]])
    assert decode(step_command(9, 4, u)).inputs.tobytes() == u.tobytes()


def test_leave_and_rejoin_of_unknown_or_present_agents_are_ignored():
    swarm = started()
    assert not swarm.apply(add_agent_command(1, (0.0, 0.0)))
    assert not swarm.apply(remove_agent_command(7))
    assert not swarm.apply(formation_command([0, 7]))
    assert swarm.apply(remove_agent_command(1))
    assert swarm.agents == (0, 2) and swarm.formation == (0, 2) and swarm.positions.shape == (2, 2)


def test_a_change_that_would_make_consensus_unstable_is_refused():
    swarm = started(19, law="consensus")
    before = swarm.snapshot()
    out = swarm.apply(add_agent_command(19, (0.0, 0.0)))
    assert not out.applied and "unstable" in out.reason and "use k <" in out.reason
    assert swarm.snapshot() == before
    assert swarm.apply(add_agent_command(19, (0.0, 0.0), in_formation=False))


@pytest.mark.parametrize("data", [b"", b"\x00", msgpack.packb({"step": 1}), msgpack.packb("step"), b"\xc1" * 100])
def test_bytes_that_are_not_a_msgpack_array_are_not_a_command(data):
    swarm = started()
    out = swarm.apply(data)
    assert (out.kind, out.applied, out.reason) == ("invalid", False, "not a formation command (expected [tag, ...])")


def test_every_command_encodes_as_a_msgpack_array_with_an_accepted_first_byte():
    from rafting.formation.commands import _ARRAY_FIRST_BYTES
    swarm = started()
    for data in (swarm.next_step_command(), msgpack.packb(["remove", 1]), msgpack.packb(list(range(70000)))):
        assert data[0] in _ARRAY_FIRST_BYTES


def test_drawing_the_starts_leaves_numpy_random_unimported():
    """The first leader draws every agent's start (and a unicycle's heading):
    numpy.random cost it 3 MiB of memory for that (issue 22)."""
    import subprocess
    import sys

    code = ("import sys; import rafting.agent.process; "
            "from rafting.formation import FormationSettings, init_command; "
            "init_command(range(200), settings=FormationSettings(dynamics='unicycle')); "
            "print('numpy.random' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_an_agents_start_depends_on_its_seed_and_id_alone_and_lies_within_the_spread():
    from rafting.formation import FormationSettings, draw_position, initial_positions

    s = FormationSettings(seed=3, spread=2.0, center=(1.0, -1.0))
    starts = initial_positions(s, range(50))
    assert np.array_equal(initial_positions(s, [7, 3]), starts[[7, 3]])  # not on who else is there
    assert np.all(np.abs(starts - np.array([1.0, -1.0])) <= 2.0)
    assert len({tuple(p) for p in starts}) == 50
    assert not np.array_equal(draw_position(FormationSettings(seed=4, spread=2.0, center=(1.0, -1.0)), 7),
                              starts[7])
