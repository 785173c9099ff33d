"""Which tests run by default, and which only in the full tier (issue 18).

`python -m pytest` answers "does it work?" in a few minutes: the unit and
paper-rule tests, the simulator's default seeds, the crash-state explorer,
and a real-process smoke set (kill -9 of the leader from a shell, the
supervisor's SIGKILL, one paper scenario, the README's quick start).
`python -m pytest --all` adds the full tier below -- every other scenario,
the README's long blocks, 30 agents, network namespaces, the benchmark
scripts' smoke runs, the type checks, the long real-process runs -- and is
what CI runs (.ci/run).  `--soak` adds the long soaks to either.

The full tier is named here, in one place, by test id prefix: a test moves
between tiers by one line, with no marker to hunt for, and an entry that
names no test any more is an error (`unmatched`), not a silent no-op.
"""

from __future__ import annotations

FULL: tuple[str, ...] = (
    # The README's long blocks (its quick start stays in the smoke set).
    "tests/e2e/test_e2e_readme.py::test_from_any_other_shell_while_it_runs",
    "tests/e2e/test_e2e_readme.py::test_the_chaos_scripts",
    "tests/e2e/test_e2e_readme.py::test_one_node_by_hand_and_its_inspection",
    # Every paper scenario but F (the smoke set's), the partition scenario and the links' (I, J).
    *(f"tests/e2e/test_e2e_scenarios.py::test_scenario_passes_its_own_expectations[{name}]" for name in "ABCDEGHIJ"),
    "tests/e2e/test_e2e_scenarios.py::test_a_partition_and_its_heal_from_a_scenario_file",
    # Long real-process runs: 60 kills and restarts, chaos, 30 agents, joins and leaves.
    "tests/e2e/test_e2e_crash_liveness.py",
    "tests/e2e/test_e2e_chaos.py",
    "tests/e2e/test_e2e_voters.py",
    "tests/e2e/test_e2e_failure_table.py",
    "tests/e2e/test_e2e_leave.py",
    "tests/e2e/test_e2e_cluster.py::test_a_join_grows_the_polygon",
    "tests/e2e/test_e2e_cluster.py::test_up_converges_to_a_pentagon_and_writes_the_run_directory",
    "tests/e2e/test_e2e_cluster.py::test_unknown_node_and_second_up_on_a_run_in_use",
    "tests/e2e/test_e2e_forget_lost_tail.py",
    # Each dynamics model and a user's law over real processes, with kills and restarts (issue 19).
    "tests/e2e/test_e2e_formation.py",
    *(f"tests/e2e/test_e2e_scenarios.py::test_scenario_passes_its_own_expectations[{name}]"
      for name in ("grid", "line", "unicycle")),
    "tests/e2e/test_e2e_links.py",  # 5 agents over 20 ms links, 3 out of range: ~9 s each
    # The fault verbs over real clusters, in both modes (their quick ones -- the netns reaper, down
    # and a supervisor that will not stop -- stay in the default run).
    "tests/e2e/test_e2e_faults.py::test_a_partition_replaces_the_fault_state_instead_of_adding_to_it",
    "tests/e2e/test_e2e_faults.py::test_heal_while_a_node_is_paused_fails_naming_it_and_its_resume_heals_it",
    "tests/e2e/test_e2e_faults.py::test_a_paused_node_dies_with_its_sigkilled_supervisor",
    "tests/e2e/test_e2e_faults.py::test_down_of_a_sigstopped_supervisor_stops_it_and_exits_0_only_once_it_is_gone",
    "tests/e2e/test_e2e_faults.py::test_isolate_partition_partition_heal_with_a_pause_and_a_restart_cut_exactly_what_they_print",
    # The web view's every action against its CLI verb, join and leave included (the page's
    # browser tests and the token's stay in the default run).
    "tests/web/test_web_cluster.py::test_each_action_has_its_cli_verbs_outcome",
    # Slow in the default run for what they add to it (issue 18: <= 4 minutes): a second join test (the
    # polygon one above is its elder), the process descriptor-limit flood, the animation from the CLI.
    "tests/e2e/test_e2e_cluster.py::test_join_count_2_prints_one_line_per_node_with_the_role_it_really_has",
    "tests/e2e/test_e2e_flood.py",
    "tests/cluster/test_cluster_plots.py::test_plot_animate_from_the_command_line",
    # The simulator's seeds 500..999 (the default run keeps 0..499; the quiet phase of issue 21 halved
    # the seeds a second).
    *(f"tests/sim/test_simulation.py::test_safety_and_liveness_hold_for_seeds[{start}]" for start in range(500, 1000, 100)),
    # Hosts in network namespaces (root only), the benchmark scripts' smoke runs, mypy.
    "tests/netns/",
    "tests/scripts/",
    "tests/raft/test_types.py",
)


def in_full_tier(nodeid: str) -> bool:
    return any(nodeid.startswith(prefix) for prefix in FULL)


def unmatched(nodeids: list[str]) -> list[str]:
    """The entries of FULL that name none of `nodeids` (a whole collection)."""
    return [prefix for prefix in FULL if not any(n.startswith(prefix) for n in nodeids)]
