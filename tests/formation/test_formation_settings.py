"""FormationSettings: defaults, and refusal of unstable gains (SCENARIOS: common conventions)."""

import dataclasses
import math

import numpy as np
import pytest

from rafting.formation.graph import lambda_max, laplacian, max_stable_gain
from rafting.formation.settings import FormationSettings


def test_every_field_has_a_default_matching_the_design():
    s = FormationSettings()
    assert (s.law, s.k, s.dt, s.radius, s.center, s.control, s.graph) == (
        "goal", 1.0, 0.1, 1.0, (0.0, 0.0), "leader", "complete")
    for f in dataclasses.fields(s):
        assert f.default is not dataclasses.MISSING, f.name
    s.validate()
    s.validate(100)  # goal tracking does not depend on the formation's size


def test_dict_round_trip_and_unknown_keys_refused():
    s = FormationSettings(law="consensus", k=0.5, center=[1.0, 2.0], graph="ring", seed=7)
    assert s.center == (1.0, 2.0)
    assert FormationSettings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="unknown formation setting.*gian"):
        FormationSettings.from_dict({"gian": 1.0})


@pytest.mark.parametrize("k", [20.0, 25.0])
def test_goal_tracking_needs_k_dt_below_two(k):
    with pytest.raises(ValueError, match=r"0 < k·dt < 2.*use k < 20"):
        FormationSettings(k=k).validate()
    FormationSettings(k=19.9).validate()


@pytest.mark.parametrize("bad", [dict(k=0.0), dict(k=-1.0), dict(dt=0.0), dict(k=math.nan),
                                 dict(law="pid"), dict(control="mob"), dict(graph="star"),
                                 dict(center=(0.0,)), dict(seed=-1), dict(seed=True), dict(spread=-1.0)])
def test_nonsense_refused(bad):
    with pytest.raises(ValueError):
        FormationSettings(**bad).validate()


def test_consensus_on_a_complete_graph_of_many_agents_is_refused_with_a_stable_gain():
    s = FormationSettings(law="consensus")
    s.validate(19)  # k·dt·λmax = 0.1·19 = 1.9 < 2
    with pytest.raises(ValueError) as err:
        s.validate(20)  # 0.1·20 = 2: marginal, not convergent
    msg = str(err.value)
    assert "unstable" in msg and "complete graph of 20 agents" in msg
    assert "2/λmax(L)" in msg and "use k < 1" in msg and 'graph="ring"' in msg
    with pytest.raises(ValueError, match="use k < 0.8"):
        s.validate(25)
    dataclasses.replace(s, k=0.79).validate(25)
    dataclasses.replace(s, graph="ring").validate(25)  # λmax(ring) < 4


@pytest.mark.parametrize("graph", ["complete", "ring"])
def test_closed_form_lambda_max_is_the_laplacians_largest_eigenvalue(graph):
    for n in range(1, 13):
        lap = laplacian(graph, n)
        assert np.allclose(lap.sum(axis=1), 0.0)
        expected = max(np.linalg.eigvalsh(lap)) if n else 0.0
        assert lambda_max(graph, n) == pytest.approx(expected, abs=1e-12)
    assert max_stable_gain(graph, 1, 0.1) == math.inf
