"""The full tier (tests/tiers.py) names tests that exist: a renamed or
removed test must not leave an entry that quietly matches nothing."""

from pathlib import Path

from tests.tiers import FULL, in_full_tier, unmatched

ROOT = Path(__file__).resolve().parents[1]


def test_every_entry_of_the_full_tier_names_a_test_file_and_test_that_exist():
    for prefix in FULL:
        path, _, name = prefix.partition("::")
        assert (ROOT / path).exists(), prefix
        if name:
            test = name.split("[")[0]
            assert f"def {test}(" in (ROOT / path).read_text(), prefix


def test_a_test_is_in_the_full_tier_by_its_id_prefix():
    assert in_full_tier("tests/netns/test_netns_lifecycle.py::test_x")
    assert in_full_tier("tests/e2e/test_e2e_scenarios.py::test_scenario_passes_its_own_expectations[A]")
    assert not in_full_tier("tests/e2e/test_e2e_scenarios.py::test_scenario_passes_its_own_expectations[F]")
    assert unmatched(["tests/netns/test_a.py::test_b"]) == [p for p in FULL if not p.startswith("tests/netns/")]
