"""What must hold after recovering any crash state: the oracle.

The workload driver keeps a ledger (`Ledger`, one per crash point) of what
the node has promised:
  - an entry (index, term) is *acknowledged* once the `persist` whose sync
    covered it returned -- from then on the node may answer RPCs counting
    it (Figure 2: "updated on stable storage before responding to RPCs");
  - it leaves the ledger as soon as the node is handed a Ready that dooms
    it: a truncation after a conflict (§5.3), an append of a different
    term at its index, or a snapshot that does not hold the log's entry at
    its last index (§7: "discard the entire log").  By Log Matching the
    leader that sent that Ready lacks the entry, so by Leader Completeness
    (§5.4.3) it was never committed and never will be: losing it costs
    nothing, and abstaining for it is needless.  (Dooming at the hand-over,
    not when the truncation returns, is what lets the oracle see a node
    that abstains for a truncation a crash interrupted.)  An entry a
    snapshot covers stays: the recovered snapshot accounts for it;
  - the hard state is acknowledged once the `persist` that saved it
    returned (a vote may have left);
  - `waited`: when a Ready ends an abstention (lowers lost_tail_term to
    0), the last index the node had synced before its loss (S: the
    highest acknowledged index when the abstention began, or the store's
    `lost_tail_index` where it keeps one), lowered when a later Ready dooms
    entries at or below it.

The checks, each a `kind` of violation:
  LOST        an acknowledged entry is neither in the recovered log with its
              term nor covered by the recovered snapshot, and the node does
              not abstain (hard_state.lost_tail_term == 0): it could vote
              for a candidate lacking an entry it helped commit;
  NEEDLESS    every acknowledged entry survived, yet the recovered node
              abstains, and the hard state the crash left did not already
              abstain (recovery invented a loss): enough such nodes wedge
              the cluster (issue 16);
  CONTRADICTS the hard state claims what the disk contradicts: an
              acknowledged entry of a term above hard_state.term, a
              lost_tail_term above the term, or lost_tail_term == 0 after an
              ended abstention without every entry through `waited`;
  HS_LOST     the recovered term is below the acknowledged one, or the same
              term with another vote (Figure 2: a vote lost is a vote that
              may be given twice);
  RAISED      recovery refused a state the model says the kernel may leave.
An unacknowledged entry of a term above the hard state's (appended before
the Ready's hard state was saved, and never answered for) is allowed: no
vote in that term left this node, and no majority can elect it in a term
whose leader's voters all voted for that leader.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rafting.raft.messages import HardState

LOST = "acknowledged entry lost without the node knowing"
NEEDLESS = "abstains though nothing synced was lost"
CONTRADICTS = "hard state claims what the log on disk contradicts"
HS_LOST = "acknowledged hard state lost"
RAISED = "recovery raised"
KINDS = (LOST, NEEDLESS, CONTRADICTS, HS_LOST, RAISED)


@dataclass
class Ledger:
    entries: dict[int, int] = field(default_factory=dict)  # index -> term, acknowledged
    hard_state: HardState = field(default_factory=HardState)
    waited: int = 0

    def copy(self) -> Ledger:
        return Ledger(dict(self.entries), self.hard_state, self.waited)

    def forget_from(self, index: int) -> None:
        for i in [i for i in self.entries if i >= index]:
            del self.entries[i]
        # A later leader may legitimately take back what the node re-fetched.
        self.waited = min(self.waited, index - 1)


@dataclass(frozen=True)
class Recovered:
    """What `DiskStorage.open` made of one crash state."""

    error: str | None = None
    left: HardState = HardState()  # the hard state file as the crash left it
    hard_state: HardState = HardState()
    snapshot_index: int = 0
    terms: tuple[tuple[int, int], ...] = ()  # (index, term) of the recovered log

    @property
    def last_index(self) -> int:
        return max([self.snapshot_index] + [i for i, _ in self.terms])


def check(ledger: Ledger, rec: Recovered) -> list[tuple[str, str]]:
    if rec.error is not None:
        return [(RAISED, rec.error)]
    found: list[tuple[str, str]] = []
    hs, terms = rec.hard_state, dict(rec.terms)
    lost = sorted(i for i, t in ledger.entries.items() if i > rec.snapshot_index and terms.get(i) != t)
    abstains = hs.lost_tail_term > 0
    if lost and not abstains:
        found.append((LOST, f"entries {_span(lost)} acknowledged, recovered log {_span(sorted(terms))}, "
                            f"snapshot through {rec.snapshot_index}, {hs}"))
    if not lost and abstains and rec.left.lost_tail_term == 0:
        found.append((NEEDLESS, f"every acknowledged entry ({_span(sorted(ledger.entries))}) survived, "
                                f"yet recovery set {hs}"))
    above = sorted(i for i, t in ledger.entries.items() if terms.get(i) == t and t > hs.term)
    if above:
        found.append((CONTRADICTS, f"acknowledged entries {_span(above)} are of a term above {hs}"))
    if hs.lost_tail_term > hs.term:
        found.append((CONTRADICTS, f"{hs}: a lost tail in a term above the current one"))
    if ledger.waited and not abstains and rec.last_index < ledger.waited:
        found.append((CONTRADICTS, f"{hs} ended an abstention that waited for index {ledger.waited}, "
                                   f"but the log ends at {rec.last_index}"))
    acked = ledger.hard_state
    if hs.term < acked.term or (hs.term == acked.term and acked.voted_for is not None
                                and hs.voted_for != acked.voted_for):
        found.append((HS_LOST, f"acknowledged {acked}, recovered {hs}"))
    return found


def _span(indexes: list[int]) -> str:
    if not indexes:
        return "none"
    if indexes == list(range(indexes[0], indexes[-1] + 1)):
        return f"{indexes[0]}..{indexes[-1]}" if len(indexes) > 1 else str(indexes[0])
    return ",".join(map(str, indexes))
