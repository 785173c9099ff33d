"""The deterministic simulator over many seeds, and the canaries that prove its
checks can fail.  `python scripts/simulate.py --seeds N` runs more seeds."""

import pytest

from rafting.sim.canaries import ALL_CANARIES, CANARIES
from rafting.sim.checks import Violation
from rafting.sim.faults import SimOptions, run_seed

# 1,000 seeds (the default run: the first 500; tests/tiers.py), in chunks so a failure names its range.
CHUNK = 100


@pytest.mark.parametrize("start", range(0, 1000, CHUNK))
def test_safety_and_liveness_hold_for_seeds(start):
    elections = committed = 0
    for seed in range(start, start + CHUNK):
        result = run_seed(seed)  # raises Violation naming the seed
        elections += result.elections
        committed += result.committed
    assert elections > 0 and committed > CHUNK  # the seeds did something


@pytest.mark.parametrize("canary", ALL_CANARIES)
def test_canary_is_caught_within_200_seeds(canary):
    options = SimOptions(canaries=frozenset({canary}))
    for seed in range(200):
        try:
            run_seed(seed, options)
        except Violation as caught:
            print(f"{canary}: caught after {seed + 1} seeds: {caught}")
            return
    pytest.fail(f"canary {canary} survived 200 seeds: the simulator's checks are blind to it")


def test_a_seed_replays_exactly():
    first, second = run_seed(12345), run_seed(12345)
    assert first == second


def test_the_same_seed_without_faults_elects_once():
    result = run_seed(7, SimOptions(fault_ticks=0, nodes=5))
    assert result.elections == 1


@pytest.mark.soak
@pytest.mark.timeout(3600)
def test_soak_many_more_seeds():
    for seed in range(1000, 21000):
        run_seed(seed)


def test_canaries_stack_over_the_real_core():
    from rafting.raft import RaftNode
    from rafting.sim.canaries import node_class

    assert node_class() is RaftNode
    every = node_class(frozenset(CANARIES))
    assert all(issubclass(every, cls) for cls in CANARIES.values())
    with pytest.raises(ValueError, match="unknown canaries"):
        node_class(frozenset({"no_such_bug"}))
    with pytest.raises(Violation):
        run_seed(0, SimOptions(canaries=frozenset({"vote_not_persisted", "apply_before_durable"})))


def test_a_vote_overtaken_by_a_later_term_in_the_same_batch_is_not_taken_for_an_unpersisted_one():
    """Seed 32670 (found by a 3,000-seed soak): node 4 grants its term-8 vote,
    then -- in the same batch -- meets term 9; the Ready persists (9, no vote)
    and sends the term-8 grant.  Safe: with term 9 on disk it can never vote in
    term 8 again.  The checker used to call it a vote sent before it was
    persisted.  (If the core's schedules change, this seed may no longer
    reach the case; the vote_not_persisted canary keeps the check honest.)"""
    run_seed(32670)
