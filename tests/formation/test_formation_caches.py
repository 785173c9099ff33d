"""What a node computes once and keeps -- the polygon, the goals under the
goal law, the digest of an unchanged state, the settings' dict -- gives the
same bits as computing it afresh, and is dropped when the state it was
computed from changes (issue 8: a learner's CPU per frame).

The digests below were printed by the code before these caches (main at
e48454e, every value computed afresh): applied.csv's digest column is
compared across nodes and runs by `check`, so its values must not move.
The starts are given as numpy drew them then (`_drawn_at_e48454e`): issue
22 moved the draw to the standard library's generator, and these digests
pin the caches, not the draw."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from rafting.formation import (
    FormationSettings,
    Swarm,
    add_agent_command,
    formation_command,
    init_command,
    remove_agent_command,
    vertices,
)

LEADER = FormationSettings()
AGENTS = FormationSettings(law="consensus", k=0.5, control="agents", radius=2, center=(1.0, -0.5), seed=7)

# (settings, digest after each step of _script), printed by e48454e.
BEFORE = {
    LEADER: ["4ec00f188c85ff3f", "6f416d1390ac1820", "1ded95b49ac86cf5", "1d464b70d1b492e3", "bb8c0ad5b5043be7",
             "2d0817c2e372577d", "a5c3d6eb014ac69e", "8d9a10c25657d057", "8d9a10c25657d057", "8d9a10c25657d057",
             "f6f8953e13ff6e9c"],
    AGENTS: ["53a9d335873d7b57", "99b8d9f1f9e7310d", "4529e2a9e684e494", "68434d5444eaaa29", "0e89e3e7355eb42d",
             "2263cbb0a545e378", "4b9946df17fd36db", "48651420bdcbd4e7", "a3a313d5b33384cb", "4e75c37aab5da395",
             "ef03fb673e6373a4", "67f116c05a31740f", "010a95618ce4d3a1", "709bd21878388b44", "353b4f361f1d4904",
             "0b749e93f9766bea", "00c4fdc7ad5260e0", "00c4fdc7ad5260e0", "00c4fdc7ad5260e0", "cfaba650446542dc"],
}
ROWS_BEFORE = {
    LEADER: [(4, 0, 0.641376526308104, -0.411511070279444, 0.7071067811865476, 0.7071067811865475, 1.1205473501930991),
             (4, 2, -1.457009986196568, -0.14899139854669957, math.nan, math.nan, math.nan)],
    AGENTS: [(4, 0, 2.3982583149689587, 0.8133913213367092, 3.192986386392369, 1.297867641775007, 0.9307577625643556),
             (4, 2, -0.3539121991885561, 0.19316407248992942, math.nan, math.nan, math.nan)],
}


def _drawn_at_e48454e(settings, agents):
    """The starts draw_position gave then: numpy's generator per (seed, agent)."""
    return np.array([np.asarray(settings.center) + np.random.default_rng([settings.seed, a]).uniform(
        -settings.spread, settings.spread, 2) for a in agents])


def _script(settings):
    """Every kind of command, refused ones too; yields the swarm after each."""
    s = Swarm(settings)
    yield s
    s.apply(init_command(range(6), positions=_drawn_at_e48454e(settings, range(6)), settings=settings))
    yield s
    for _ in range(3):
        if settings.control == "leader":
            s.apply(s.next_step_command())
        else:
            for a in (0, 2, 5):
                s.apply(s.next_input_command(a))
                yield s
            s.apply(s.next_close_command())
        yield s
    # The second formation names a removed agent and the bytes are no command: both refused.
    for c in (formation_command([0, 1, 3, 5]), add_agent_command(9, (0.25, -1.5)), remove_agent_command(1),
              formation_command([0, 1, 3, 5]), b"garbage"):
        s.apply(c)
        yield s
    s.apply(s.next_step_command() if settings.control == "leader" else s.next_close_command())
    yield s


def _same(a, b):
    """Rows equal bit for bit, NaN included."""
    return len(a) == len(b) and all(repr(x) == repr(y) for x, y in zip(a, b))


@pytest.mark.parametrize("settings", [LEADER, AGENTS], ids=["leader-goal", "agents-consensus"])
def test_digests_and_rows_are_those_computed_before_the_caches(settings):
    digests = [s.digest() for s in _script(settings)]
    assert digests == BEFORE[settings]
    *_, last = _script(settings)
    assert all(_same(r, want) for r, want in zip(last.rows()[:2], ROWS_BEFORE[settings]))


@pytest.mark.parametrize("settings", [LEADER, AGENTS], ids=["leader-goal", "agents-consensus"])
def test_a_kept_digest_is_the_hash_of_the_snapshot_after_every_command(settings):
    for s in _script(settings):
        assert s.digest() == hashlib.blake2b(s.snapshot(), digest_size=8).hexdigest()


@pytest.mark.parametrize("settings", [LEADER, AGENTS], ids=["leader-goal", "agents-consensus"])
def test_kept_goals_equal_a_fresh_swarms_after_every_command(settings):
    for s in _script(settings):
        s.rows()  # fills what is kept
        fresh = Swarm.restore(s.snapshot())  # keeps nothing yet
        assert s.goals().tobytes() == fresh.goals().tobytes()
        assert _same(s.rows(), fresh.rows())
        assert s.control_inputs().tobytes() == fresh.control_inputs().tobytes()
        for agent in s.agents:
            assert _same(s.rows(only=agent), [r for r in fresh.rows() if r[1] == agent])


def test_goals_handed_out_are_the_callers_to_change():
    s = Swarm(LEADER)
    s.apply(init_command(range(4), settings=LEADER))
    g = s.goals()
    g[:] = 7.0
    assert not np.any(s.goals() == 7.0)


def test_vertices_are_computed_once_and_read_only():
    v = vertices(12, 2.0, (1.0, -1.0))
    assert vertices(12, 2, [1, -1]) is v  # the same polygon however its numbers are spelled
    with pytest.raises(ValueError):
        v[0, 0] = 0.0
    for r in range(12):
        angle = 2.0 * math.pi * r / 12 + math.pi / 12
        assert (v[r, 0], v[r, 1]) == (1.0 + 2.0 * math.cos(angle), -1.0 + 2.0 * math.sin(angle))


@pytest.mark.parametrize("settings", [LEADER, AGENTS])
def test_settings_dict_is_asdicts_in_field_order(settings):
    want = dataclasses.asdict(settings)
    want["center"] = list(settings.center)
    want["points"] = [list(p) for p in settings.points]  # msgpack and TOML spell a pair as a list
    got = settings.to_dict()
    assert list(got) == list(want) and got == want
    got["center"].append(0.0)  # the caller's to change
    assert settings.to_dict() == want
