"""A user's control law (issue 19): loaded by name, called with keyword
arguments only, equal to the reference; a law that raises or returns the
wrong shape is a LawError naming the law and the frame; a node whose copy
of the law's module differs from the swarm's halts rather than diverge."""

import textwrap

import numpy as np
import pytest

from rafting.formation import FormationSettings, LawError, Swarm, init_command, initial_positions
from rafting.formation.reference import integrate_state
from rafting.formation.user_law import fingerprint_of, load

LAW = """
import numpy as np

def law(*, x, goals, k, dt, laplacian, **extra):
    seen.append(sorted(extra))
    assert laplacian.shape == (len(x), len(x)) and dt > 0
    return k * (goals - x)

def boom(x, goals, k, **_):
    raise RuntimeError("the law fell over")

def wrong(x, goals, k, **_):
    return (goals - x)[:, :1]

def words(x, **_):
    return "fast"

def nan(x, goals, k, **_):
    return (goals - x) * np.nan

seen = []
"""


@pytest.fixture
def law_module(tmp_path, monkeypatch):
    """A module `mylaw_<n>` outside the project, on sys.path; returns its name and path."""
    name = f"mylaw_{abs(hash(tmp_path)) % 10 ** 8}"
    path = tmp_path / f"{name}.py"
    path.write_text(textwrap.dedent(LAW))
    monkeypatch.syspath_prepend(str(tmp_path))
    return name, path


def started(settings, agents=(0, 1, 2)):
    swarm = Swarm(settings)
    assert swarm.apply(init_command(agents, settings=settings, law=swarm.law_fingerprint))
    return swarm


@pytest.mark.parametrize("dynamics,extra", [("single", []), ("double", ["v"]), ("unicycle", ["theta"])])
def test_a_user_law_drives_each_model_like_the_reference(law_module, dynamics, extra):
    name, _ = law_module
    s = FormationSettings(law=f"{name}:law", dynamics=dynamics, seed=3)
    swarm = started(s)
    xs = [swarm.positions]
    for _ in range(300):
        assert swarm.apply(swarm.next_step_command())
        xs.append(swarm.positions)
    assert np.max(swarm.errors()) < 1e-3
    rx, _ = integrate_state(s, initial_positions(s, [0, 1, 2]), 300)
    assert np.array(xs).tobytes() == rx.tobytes()
    assert load(s.law).function.__globals__["seen"][-1] == extra  # v or theta where the model has them


def test_the_example_law_is_a_complete_law():
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parents[2] / "examples"))
    try:
        for law, dyn in (("my_law:saturated", "single"), ("my_law:damped_pd", "double")):
            s = FormationSettings(law=law, dynamics=dyn)
            swarm = started(s)
            for _ in range(400):
                assert swarm.apply(swarm.next_step_command())
            assert np.max(swarm.errors()) < 1e-3, law
    finally:
        sys.path.remove(str(Path(__file__).parents[2] / "examples"))


@pytest.mark.parametrize("function,message", [
    ("boom", r"law mylaw_\d+:boom computing frame 1 raised RuntimeError: the law fell over"),
    ("wrong", r"law mylaw_\d+:wrong computing frame 1 returned shape \(3, 1\), expected \(3, 2\)"),
    ("words", r"law mylaw_\d+:words computing frame 1 returned str, not numbers"),
    ("nan", r"law mylaw_\d+:nan computing frame 1 returned a non-finite input"),
])
def test_a_law_that_raises_or_returns_the_wrong_thing_is_a_clear_error_and_changes_nothing(
        law_module, function, message):
    name, _ = law_module
    swarm = started(FormationSettings(law=f"{name}:{function}"))
    before = swarm.digest()
    with pytest.raises(LawError, match=message):
        swarm.next_step_command()
    with pytest.raises(LawError, match=message):
        swarm.next_input_command(1)
    assert swarm.digest() == before and swarm.frame == 0


def test_names_that_cannot_be_a_law_are_refused_by_validate_and_load(law_module):
    name, _ = law_module
    for bad in ("nomodule", "a.b:", ":f", "1x:f", "a b:f"):
        with pytest.raises(ValueError, match="law"):
            FormationSettings(law=bad).validate()
    with pytest.raises(LawError, match="cannot find the law's module 'no_such_module_here'"):
        load("no_such_module_here:f")
    with pytest.raises(LawError, match="has no function 'missing'"):
        load(f"{name}:missing")


def test_a_node_whose_copy_of_the_law_differs_halts_and_applies_nothing_more(law_module):
    name, path = law_module
    s = FormationSettings(law=f"{name}:law")
    leader = started(s)
    init = init_command([0, 1, 2], settings=s, law=leader.law_fingerprint)
    step = leader.next_step_command()
    old = fingerprint_of(name)
    path.write_text(path.read_text() + "\n# a changed copy\n")
    new = fingerprint_of(name)
    assert new != old
    follower = Swarm(s)
    out = follower.apply(init)
    assert not out and follower.halted
    for part in (s.law, old, new):
        assert part in follower.halted
    assert not follower.apply(step) and "halted" in follower.apply(step).reason
    assert not follower.initialized and follower.frame == 0
    # Restarting from a snapshot taken with the old copy halts too.
    leader.apply(step)
    restored = Swarm.restore(leader.snapshot())
    assert restored.halted and new in restored.halted and restored.frame == 1


def test_a_built_in_law_node_refuses_a_swarm_set_up_with_a_user_law():
    out = Swarm().apply(init_command([0, 1], law="0123456789abcdef"))
    assert not out and "(built-in)" in out.reason
