"""Who hears whom: the one fault state that `partition`, `isolate` and `heal` set.

The supervisor keeps it (cluster/supervisor/faults.py), and each mode carries it out by
its own mechanism: in a loopback run every node is told the whole set of
peers it must not hear (rafting/net/transport.py's block set, replaced
whole); in a `--netns` run the links are put on bridges or taken down
(cluster/supervisor/netns.py).  Whatever the mode, the state means the same.

A verb replaces the state whole, it never adds to it: `isolate 2` and then
`partition 0` is the cut {0} | the rest -- node 2 is back with the others --
so what a verb prints is what holds.

`Reach(apart)`: each group of `apart` hears only itself, and every node in
no group (one started later too) hears only the others in no group.
`Reach()` is a healed network: everyone hears everyone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable


@dataclass(frozen=True)
class Reach:
    apart: tuple[frozenset[int], ...] = ()

    @classmethod
    def cut(cls, group: Iterable[int]) -> "Reach":
        """`group` cut off from the rest (`isolate N` is the cut {N})."""
        group = frozenset(group)
        return cls((group,)) if group else cls()

    @property
    def healed(self) -> bool:
        return not self.apart

    def _group(self, node: int, nodes: Iterable[int]) -> frozenset[int]:
        nodes = frozenset(nodes) | {node}
        for group in self.apart:
            if node in group:
                return group & nodes
        return nodes.difference(*self.apart)

    def blocked(self, node: int, nodes: Iterable[int]) -> frozenset[int]:
        """The nodes of `nodes` whose traffic `node` must drop."""
        nodes = frozenset(nodes)
        return nodes - self._group(node, nodes) - {node}

    def groups(self, nodes: Iterable[int]) -> list[list[int]]:
        """Every node of `nodes` in exactly one group: the cut groups first,
        as the verb named them, then the rest."""
        nodes = frozenset(nodes)
        out = [sorted(g & nodes) for g in self.apart if g & nodes]
        rest = nodes.difference(*self.apart)
        return out + ([sorted(rest)] if rest else [])

    def describe(self, nodes: Iterable[int]) -> str:
        """`[0, 1] | [2, 3, 4]`, as the verbs print it (and events record it)."""
        return " | ".join(str(g) for g in self.groups(nodes))


def not_applied(problems: dict[int, str]) -> str:
    """`node 3 did not apply it: paused (SIGSTOP) ...; node 4 did not ...`"""
    return "; ".join(f"node {n} did not apply it: {why}" for n, why in sorted(problems.items()))
