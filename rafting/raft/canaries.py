"""Deliberate bugs the test harness switches on to prove that the simulator's
checks can fail.  Nothing outside tests may pass them (`RaftNode(...,
_canaries=...)`); each is named where the rule it breaks is enforced."""

from __future__ import annotations

CANARIES = frozenset(
    {
        "vote_without_log_check",
        "commit_previous_term_by_counting",
        "vote_not_persisted",
        "apply_before_durable",
        "keep_conflicting_entries",
        "config_on_commit",
        "snapshot_forgets_config",
        "vote_despite_lost_tail",
        "ignore_lost_tail",
    }
)
