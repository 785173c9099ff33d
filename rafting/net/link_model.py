"""Links like a swarm's radio: delay, jitter, loss and range at the sender.

Below Raft and above the socket.  Every Raft message a node sends to a peer
is judged here before it is queued for that peer (transport.py `send`), in
this order:

    range   the peer is farther than `range` metres from this node, judged
            on the positions this node has applied (a callback: the net
            layer knows nothing of the swarm) -- dropped;
    loss    with probability `loss` -- dropped;
    delay   held back for `delay_ms` plus a uniform draw in ±`jitter_ms`
            (never below zero), then queued.

A dropped message is never written: TCP does not see it, so it is not
retransmitted, and Raft's own retries cover it (§5.3: "if followers crash or
run slowly, or if network packets are lost, the leader retries
AppendEntries RPCs indefinitely").

Reordering is allowed, by choice.  Each message's delay is drawn on its own,
so a message may overtake an earlier one to the same peer, as packets on a
radio do; Raft is correct under "network delays, partitions, and packet
loss, duplication, and reordering" (§2), and the simulator reorders too.
The TCP stream under the model keeps the order in which messages leave it.

Replayable draws.  Node i draws from its own generator seeded with
(`link_seed`, i), one draw per judged message: the same sequence of sends
meets the same losses and delays.  Which messages are sent when still
depends on the scheduler, so a real-process run is replayable in its draws,
not bit for bit.

Not shaped: handshakes, admin requests and their answers (the supervisor's,
`status`, the agents' inputs forwarded to the leader over the admin RPC) --
they are the operator's and the test bench's, not the radio's.

Per-pair overrides (`[[links.pair]] a = 0, b = 3, loss = 1.0`) apply to both
directions of the pair; a key a pair leaves out is the table's.  The model
is changed at run time (`rafting-cluster links`) with `LinkModel.set`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

MS = {"unit": "ms"}
Position = tuple[float, float]
PositionOf = Callable[[int], "Position | None"]

LINK_KEYS = ("delay_ms", "jitter_ms", "loss", "range")
"""What a link is made of: the keys a pair may override and `links` may change."""


@dataclass(frozen=True, slots=True)
class Link:
    """The resolved parameters of the link between two nodes."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    range: float = 0.0

    @property
    def shaped(self) -> bool:
        return bool(self.delay_ms or self.jitter_ms or self.loss or self.range)


def check_link(values: Mapping[str, Any], where: str) -> None:
    """Refuse a delay, jitter, loss or range out of its bounds (ValueError naming `where`)."""
    for key in ("delay_ms", "jitter_ms", "range"):
        value = values.get(key)
        if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{where}{key} must be a number >= 0, got {value!r}")
    loss = values.get("loss")
    if loss is not None and not (isinstance(loss, (int, float)) and 0 <= loss <= 1):
        raise ValueError(f"{where}loss must be a probability in [0, 1], got {loss!r}")


@dataclass(frozen=True, slots=True)
class LinkPair:
    """A `[[links.pair]]` entry: the link between nodes `a` and `b` (both
    ways); a value left None is the table's."""

    a: int
    b: int
    delay_ms: float | None = None
    jitter_ms: float | None = None
    loss: float | None = None
    range: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.a, bool) or isinstance(self.b, bool) or not isinstance(self.a, int) \
                or not isinstance(self.b, int) or self.a < 0 or self.b < 0 or self.a == self.b:
            raise ValueError(f"a pair needs two different node ids a and b >= 0, got a = {self.a!r}, b = {self.b!r}")
        check_link({k: getattr(self, k) for k in LINK_KEYS}, f"pair {self.a},{self.b}: ")

    def joins(self, x: int, y: int) -> bool:
        return {self.a, self.b} == {x, y}

    def overrides(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in LINK_KEYS if getattr(self, k) is not None}

    @classmethod
    def from_table(cls, table: Any, where: str) -> LinkPair:
        """One entry of a file's `[[links.pair]]` (ValueError naming `where` and the key)."""
        if not isinstance(table, Mapping):
            raise ValueError(f"{where}: each [[links.pair]] must be a table, got {table!r}")
        known = ("a", "b", *LINK_KEYS)
        unknown = set(table) - set(known)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; known: {list(known)}")
        if "a" not in table or "b" not in table:
            raise ValueError(f"{where}: a pair needs both a and b")
        values: dict[str, Any] = {k: float(v) if k in LINK_KEYS and isinstance(v, int) and not isinstance(v, bool)
                                  else v for k, v in table.items()}
        try:
            return cls(**values)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    def to_table(self) -> dict[str, Any]:
        return {"a": self.a, "b": self.b, **self.overrides()}


@dataclass(frozen=True, slots=True)
class LinkSettings:
    delay_ms: float = field(default=0.0, metadata=MS)
    """Each Raft message is held back this long at its sender (0: sent at once)."""
    jitter_ms: float = field(default=0.0, metadata=MS)
    """... plus a uniform draw in ±jitter_ms (never below zero); messages may overtake each other."""
    loss: float = 0.0
    """Probability that a Raft message is dropped at its sender (never sent)."""
    range: float = field(default=0.0, metadata={"unit": "m"})
    """Radio range: a message to an agent farther than this, by the positions the sender has applied, is dropped (0: unlimited)."""
    link_seed: int = 0
    """Seed of the link model's draws; node i draws from (link_seed, i), so a run's losses and delays are replayable."""
    pair: tuple[LinkPair, ...] = field(default=(), metadata={"option": False})
    """Per-pair overrides: [[links.pair]] a = 0, b = 3 and any of delay_ms, jitter_ms, loss, range."""

    def __post_init__(self) -> None:
        if isinstance(self.pair, list):
            object.__setattr__(self, "pair", tuple(self.pair))
        check_link({k: getattr(self, k) for k in LINK_KEYS}, "")

    @property
    def default(self) -> Link:
        return Link(self.delay_ms, self.jitter_ms, self.loss, self.range)

    def link(self, x: int, y: int) -> Link:
        """The link between `x` and `y`: the table's, with the pairs naming
        both laid over it in order (a later entry wins)."""
        values = {k: getattr(self, k) for k in LINK_KEYS}
        for pair in self.pair:
            if pair.joins(x, y):
                values |= pair.overrides()
        return Link(**values)

    @property
    def shaped(self) -> bool:
        return self.default.shaped or any(pair.overrides() for pair in self.pair)

    def changed(self, changes: Mapping[str, float], pair: tuple[int, int] | None = None) -> LinkSettings:
        """These settings with `changes` (keys of LINK_KEYS) made: to the
        table, or -- with `pair` -- to that pair's entry (added if new)."""
        unknown = set(changes) - set(LINK_KEYS)
        if unknown:
            raise ValueError(f"unknown link key(s) {sorted(unknown)}; known: {list(LINK_KEYS)}")
        check_link(changes, "")
        values: dict[str, Any] = {k: float(v) for k, v in changes.items()}
        if pair is None:
            return replace(self, **values)
        a, b = pair
        entries = [p for p in self.pair if not p.joins(a, b)]
        old = next((p for p in self.pair if p.joins(a, b)), None)
        entries.append(replace(old, **values) if old is not None else LinkPair(a, b, **values))
        return replace(self, pair=tuple(entries))

    def to_table(self) -> dict[str, Any]:
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "pair"}
        out["pair"] = [p.to_table() for p in self.pair]
        return out


def describe_links(settings: LinkSettings) -> str:
    """e.g. "delay 20 ms ± 10, loss 0.05, range 3 m; pair 0,3: loss 1" ("clean" when nothing is shaped)."""
    def words(values: Mapping[str, float]) -> list[str]:
        out = []
        if values.get("delay_ms") or values.get("jitter_ms"):
            out.append(f"delay {values.get('delay_ms', 0):g} ms ± {values.get('jitter_ms', 0):g}")
        elif "delay_ms" in values or "jitter_ms" in values:
            out.append("no delay")
        if "loss" in values:
            out.append(f"loss {values['loss']:g}")
        if "range" in values:
            out.append(f"range {values['range']:g} m" if values["range"] else "range unlimited")
        return out
    table = {k: getattr(settings, k) for k in LINK_KEYS if getattr(settings, k)}
    text = ", ".join(words(table)) or "clean"
    for pair in settings.pair:
        text += f"; pair {pair.a},{pair.b}: " + (", ".join(words(pair.overrides())) or "the table's")
    return text


@dataclass(slots=True)
class LinkStats:
    lost: int = 0  # dropped by `loss`
    out_of_range: int = 0  # dropped by `range`
    delayed: int = 0  # held back (delay or jitter), then handed on


class LinkModel:
    """The sender's side of every link of one node.  `judge(peer)` says
    what becomes of one message: None (dropped), or the seconds to hold it."""

    def __init__(self, node_id: int, settings: LinkSettings = LinkSettings(),
                 position_of: PositionOf = lambda node: None,
                 on_range: Callable[[int, bool, float], None] | None = None) -> None:
        self.id = node_id
        self.rng = random.Random(f"rafting-links:{settings.link_seed}:{node_id}")
        self.position_of = position_of
        self.on_range = on_range  # (peer, in_range, distance): a peer left or came back into range
        self.stats: dict[int, LinkStats] = {}
        self.out_of_range: dict[int, float] = {}  # peer -> its distance when last judged out of range
        self.settings = settings
        self.shaped = settings.shaped  # False: every message passes untouched (the transport asks first)
        self._links: dict[int, Link] = {}

    def set(self, settings: LinkSettings) -> None:
        """Links from now on (a run-time change); the draws go on from where they were."""
        self.settings = settings
        self.shaped = settings.shaped
        self._links.clear()
        for peer in list(self.out_of_range):
            if not self.link(peer).range:
                self._in_range(peer, math.nan)

    def link(self, peer: int) -> Link:
        link = self._links.get(peer)
        if link is None:
            link = self._links[peer] = self.settings.link(self.id, peer)
        return link

    def judge(self, peer: int) -> float | None:
        """What becomes of one message to `peer`: None if it is dropped,
        else how long (seconds) to hold it before it is queued."""
        link = self.link(peer)
        if not link.shaped:
            return 0.0
        stats = self.stats.get(peer)
        if stats is None:
            stats = self.stats[peer] = LinkStats()
        if link.range:
            distance = self.distance(peer)
            if distance is not None and distance > link.range:
                stats.out_of_range += 1
                if peer not in self.out_of_range and self.on_range is not None:
                    self.on_range(peer, False, distance)
                self.out_of_range[peer] = distance
                return None
            if peer in self.out_of_range:
                self._in_range(peer, math.nan if distance is None else distance)
        elif peer in self.out_of_range:
            self._in_range(peer, math.nan)
        if link.loss and self.rng.random() < link.loss:
            stats.lost += 1
            return None
        if not (link.delay_ms or link.jitter_ms):
            return 0.0
        jitter = self.rng.uniform(-link.jitter_ms, link.jitter_ms) if link.jitter_ms else 0.0
        stats.delayed += 1
        return max(0.0, link.delay_ms + jitter) / 1000

    def distance(self, peer: int) -> float | None:
        """How far `peer` is from this node by this node's positions (None: unknown)."""
        here, there = self.position_of(self.id), self.position_of(peer)
        if here is None or there is None:
            return None
        return math.hypot(there[0] - here[0], there[1] - here[1])

    def _in_range(self, peer: int, distance: float) -> None:
        del self.out_of_range[peer]
        if self.on_range is not None:
            self.on_range(peer, True, distance)

    def status(self) -> dict[str, Any]:
        """What `status` shows of the links: the settings, the peers now out
        of range (with their distance), and per-peer counts."""
        return {"settings": self.settings.to_table(),
                "out_of_range": {str(p): round(d, 3) for p, d in sorted(self.out_of_range.items())},
                "peers": {str(p): {"lost": s.lost, "out_of_range": s.out_of_range, "delayed": s.delayed}
                          for p, s in sorted(self.stats.items())}}
