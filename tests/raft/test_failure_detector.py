"""The adaptive election timeout (rafting/raft/detector.py): a follower
judges its leader's silence against the arrival history of its messages
(φ accrual, Hayashibara et al. 2004), between a floor and a ceiling, with a
random spread on top.  Pure and deterministic: ticks and a seeded Random."""

import math
import random
import statistics

import pytest

from rafting.raft import AppendEntries, ClusterConfig, RaftNode, RaftSettings, Role
from rafting.raft.detector import MIN_GAPS, ROUNDING_VARIANCE, SilenceDetector, phi_to_sigmas

# A 2-tick heartbeat, a floor of 6 ticks (3 beats) and a ceiling of 30.
FAST = RaftSettings(heartbeat_ticks=2, election_ticks_min=6, election_ticks_max=30, election_spread_ticks=4)
FIXED_FAST = RaftSettings(heartbeat_ticks=2, election_ticks_min=6, election_ticks_max=10, adaptive_timeout=False)


def feed(detector: SilenceDetector, gaps, term: int = 1, leader: int = 1, start: int = 100) -> None:
    now = start
    detector.heard(term, leader, now)
    for gap in gaps:
        now += gap
        detector.heard(term, leader, now)


# --- the detector alone --------------------------------------------------------


def test_phi_threshold_is_a_number_of_deviations():
    """φ = -log10 P(gap > t) passes Φ where t = μ + z·σ: Φ = 8 is about 5.6σ."""
    assert phi_to_sigmas(8.0) == pytest.approx(5.612, abs=1e-3)
    assert phi_to_sigmas(1.0) == pytest.approx(1.2816, abs=1e-3)  # 10 % of gaps are longer


def test_no_opinion_until_enough_gaps():
    d = SilenceDetector(window=100, phi=8.0)
    feed(d, [5] * (MIN_GAPS - 1))
    assert d.patience() is None
    feed(d, [5], start=100 + 5 * (MIN_GAPS - 1))
    assert d.samples == MIN_GAPS and d.patience() is not None


def test_a_regular_heartbeat_gives_mean_plus_the_rounding_spread():
    d = SilenceDetector(window=100, phi=8.0)
    feed(d, [5] * 20)
    assert d.mean() == 5 and d.variance() == 0
    assert d.patience() == math.ceil(5 + phi_to_sigmas(8.0) * math.sqrt(ROUNDING_VARIANCE))  # 8 ticks


def test_jitter_makes_the_detector_patient_by_mean_and_deviation():
    rng = random.Random(7)
    gaps = [rng.randint(1, 9) for _ in range(50)]
    d = SilenceDetector(window=100, phi=8.0)
    feed(d, gaps)
    assert d.mean() == pytest.approx(statistics.mean(gaps))
    assert d.variance() == pytest.approx(statistics.variance(gaps))
    want = math.ceil(statistics.mean(gaps) + phi_to_sigmas(8.0) * statistics.stdev(gaps))
    assert d.patience() == want
    regular = SilenceDetector(window=100, phi=8.0)
    feed(regular, [5] * 50)
    assert d.patience() > regular.patience() + 5


def test_several_messages_in_one_tick_are_one_arrival():
    d = SilenceDetector(window=100, phi=8.0)
    for now in (10, 10, 10, 15, 15, 20, 25, 25, 30):
        d.heard(1, 1, now)
    assert d.samples == 4 and d.mean() == 5


def test_a_new_leader_or_term_starts_a_new_history():
    d = SilenceDetector(window=100, phi=8.0)
    feed(d, [9, 1, 9, 1, 9, 1])
    d.heard(2, 1, 1000)  # a new term, the same leader
    assert d.samples == 0 and d.patience() is None
    feed(d, [5] * 6, term=2, leader=3, start=1000)
    assert d.samples == 6 and d.mean() == 5


def test_the_window_forgets_old_jitter():
    d = SilenceDetector(window=10, phi=8.0)
    feed(d, [1, 15] * 20)
    jittery = d.patience()
    feed(d, [5] * 10, start=10_000)
    assert d.samples == 10 and d.variance() == 0
    assert d.patience() == 8 < jittery


# --- the settings ----------------------------------------------------------------


@pytest.mark.parametrize("bad", [dict(election_spread_ticks=0), dict(detector_phi=0.0), dict(detector_phi=13.0),
                                 dict(detector_window=MIN_GAPS - 1)])
def test_bad_detector_settings_are_refused(bad):
    with pytest.raises(ValueError, match="election_spread_ticks|detector_phi"):
        RaftSettings(**bad)


def test_the_spread_fits_between_floor_and_ceiling():
    assert RaftSettings(heartbeat_ticks=1, election_ticks_min=3, election_ticks_max=5).spread_ticks == 2
    assert RaftSettings().spread_ticks == RaftSettings().election_spread_ticks == 4


# --- a follower driven by hand -----------------------------------------------------


def follower(settings: RaftSettings, seed: int = 1) -> RaftNode:
    node = RaftNode(2, settings, random.Random(seed), initial_config=ClusterConfig(frozenset({1, 2, 3})))
    node.ready()
    return node


def beat(node: RaftNode) -> None:
    node.step(1, AppendEntries(term=1, leader_id=1, prev_log_index=1, prev_log_term=0, entries=(), leader_commit=0))
    node.ready()


def heartbeats(node: RaftNode, gaps) -> None:
    """The leader's messages arrive after each of `gaps` ticks."""
    beat(node)
    for gap in gaps:
        for _ in range(gap):
            node.tick()
            assert node.role is Role.FOLLOWER, "campaigned while its leader still spoke"
        beat(node)


def ticks_to_campaign(node: RaftNode, limit: int = 1000) -> int:
    for n in range(1, limit):
        node.tick()
        if node.role is not Role.FOLLOWER:
            return n
    raise AssertionError("never campaigned")


@pytest.mark.parametrize("seed", range(20))
def test_a_clean_leader_is_suspected_at_the_floor_plus_the_spread(seed):
    """Clean links: a 2-tick heartbeat's follower suspects a silent leader
    after 6 to 9 ticks (floor 6, spread 4), far below the ceiling of 30
    (and below the fixed timeout's [6, 30) average)."""
    node = follower(FAST, seed)
    heartbeats(node, [2] * 30)
    assert FAST.election_ticks_min <= ticks_to_campaign(node) < FAST.election_ticks_min + FAST.election_spread_ticks


def test_before_any_history_the_fixed_randomized_timeout_applies():
    timeouts = set()
    for seed in range(200):
        node = follower(FAST, seed)
        beat(node)  # one arrival: no gap yet
        timeouts.add(ticks_to_campaign(node))
    assert min(timeouts) >= FAST.election_ticks_min and max(timeouts) < FAST.election_ticks_max
    assert max(timeouts) > FAST.election_ticks_min + FAST.election_spread_ticks  # the wide spread of §5.2


def jittered(seed: int, n: int = 200) -> list[int]:
    """A 2-tick heartbeat whose messages are late by 0..6 ticks each (and may overtake)."""
    rng = random.Random(seed)
    arrivals = sorted(2 * k + rng.randint(0, 6) for k in range(n))
    return [b - a for a, b in zip(arrivals, arrivals[1:]) if b > a]


@pytest.mark.parametrize("seed", range(10))
def test_jitter_does_not_make_the_adaptive_follower_campaign(seed):
    """Heartbeats late by up to 6 ticks leave gaps of up to 8: the adaptive
    follower, having measured them, waits longer than that and never
    campaigns while the leader speaks."""
    node = follower(FAST, seed)
    gaps = jittered(seed)
    heartbeats(node, gaps[:20])  # learning: the early gaps are within the floor
    heartbeats(node, gaps[20:])
    assert node.role is Role.FOLLOWER and node.term == 1
    assert node.detector.patience() > max(gaps) - 1


def test_the_same_jitter_makes_a_fixed_short_timeout_campaign():
    """For contrast -- the test above can fail: a fixed timeout of 6 to 9
    ticks (as fast as the adaptive one on clean links) campaigns under the
    same jitter."""
    campaigned = 0
    for seed in range(10):
        node = follower(FIXED_FAST, seed)
        try:
            heartbeats(node, jittered(seed))
        except AssertionError:
            campaigned += 1
    assert campaigned >= 5


def test_the_timeout_stays_below_the_ceiling():
    """A leader heard only every 40 ticks: the follower's patience is
    capped below the ceiling (it campaigns within election_ticks_max)."""
    node = follower(FAST)
    beat(node)
    for _ in range(MIN_GAPS + 1):
        for _ in range(FAST.election_ticks_max - 2):
            node.tick()
        beat(node)
    assert FAST.election_ticks_max - FAST.election_spread_ticks <= ticks_to_campaign(node) < FAST.election_ticks_max


def test_a_follower_in_touch_refuses_votes_until_the_floor():
    """The lease (thesis §4.2.3) is the floor, the soonest any detector
    fires: a clean follower grants a pre-vote once silent for
    election_ticks_min, not before."""
    from rafting.raft import RequestVote, RequestVoteResponse
    node = follower(FAST)
    heartbeats(node, [2] * 30)
    ask = RequestVote(term=2, candidate_id=3, last_log_index=1, last_log_term=0, pre_vote=True)
    for silence in range(FAST.election_ticks_min + 1):
        node.step(3, ask)
        answers = [m for _, m in node.ready().messages if isinstance(m, RequestVoteResponse)]
        assert bool(answers and answers[0].vote_granted) == (silence >= FAST.election_ticks_min)
        node.tick()


def test_the_detector_settings_are_raft_table_keys_in_milliseconds():
    from rafting.settings import RaftTable, SettingsError

    core = RaftTable(heartbeat_ms=20.0, election_min_ms=60.0, election_spread_ms=40.0, detector_phi=6.0).in_ticks()
    assert (core.heartbeat_ticks, core.election_ticks_min, core.election_spread_ticks, core.detector_phi) == (2, 6, 4, 6.0)
    assert core.adaptive_timeout and not RaftTable(adaptive_timeout=False).in_ticks().adaptive_timeout
    with pytest.raises(SettingsError, match=r"\[raft\].*detector_phi"):
        RaftTable(detector_phi=20.0).validate()
