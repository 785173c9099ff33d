"""The fault vocabulary of the supervisor, shared by scenario files, the CLI
verbs and `rafting-cluster chaos`.

An `Action` names what to do (`kill`, `restart`, `pause`, `resume`, `join`,
`leave`, `transfer`, `partition`, `isolate`, `heal`, `reshape`, `links`), to
whom, and -- in a scenario -- at which frame.  `partition`, `isolate` and `heal` move or take
down links in a `--netns` run, and ask the nodes to drop messages otherwise.
`links` changes the radio-like links of rafting/net/link_model.py from then
on (some of delay_ms, jitter_ms, loss, range; for every link, or with
`pair = [a, b]` for that pair's); being the network's, it may also be
scheduled `at_s` seconds after the run began instead of at a frame -- the
one way to act on a swarm whose frames stand still because it is out of
radio range.  A target is a node id or one of the words a schedule needs
before it knows who will lead: "leader", "follower" (the lowest-numbered
live follower), "next" (the node after the leader, round robin) and
"last-killed".  `reshape` takes no node but a `shape` (and optionally
`spacing`, `heading`, `points`: rafting/formation/shapes), which the leader
proposes as a replicated entry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rafting.net.link_model import LINK_KEYS, check_link

VERBS = ("kill", "restart", "pause", "resume", "join", "leave", "transfer", "partition", "isolate", "heal", "reshape",
         "links")
SHAPE_KEYS = ("shape", "spacing", "heading", "points")  # a reshape's own keys
TARGET_WORDS = ("leader", "follower", "next", "last-killed")
SIGNALS = ("KILL", "TERM", "STOP", "CONT", "INT")
NEEDS_TARGET = {"kill", "restart", "pause", "resume", "leave", "transfer", "isolate"}


class ActionError(ValueError):
    """An action that cannot be understood or carried out."""


class NotMade(ActionError):
    """An action refused before anything was done: the cluster is as it was.
    The supervisor's answer says so (`"made": false`), so that chaos can
    tell a fault the cluster's state changed under (its target gone, the
    leadership moved) from one that was made and did not turn out."""


@dataclass(frozen=True)
class Action:
    do: str
    node: int | str | None = None
    frame: int | None = None
    signal: str = "KILL"
    count: int = 1
    group: tuple = field(default=())  # partition: the nodes cut off from the rest; links: the pair
    shape: tuple = field(default=())  # reshape: (key, value) pairs of SHAPE_KEYS
    links: tuple = field(default=())  # links: the (key, value) changes, keys of LINK_KEYS
    at_s: float | None = None  # links: seconds after the run began, instead of a frame

    def __post_init__(self) -> None:
        if self.do not in VERBS:
            raise ActionError(f"unknown action {self.do!r}; known: {', '.join(VERBS)}")
        if self.do in NEEDS_TARGET and self.node is None:
            raise ActionError(f"{self.do} needs a node")
        if isinstance(self.node, str) and self.node not in TARGET_WORDS:
            raise ActionError(f"node must be an id or one of {', '.join(TARGET_WORDS)}, got {self.node!r}")
        if isinstance(self.node, bool) or (isinstance(self.node, int) and self.node < 0):
            raise ActionError(f"node must be a non-negative id, got {self.node!r}")
        if self.signal not in SIGNALS:
            raise ActionError(f"signal must be one of {', '.join(SIGNALS)}, got {self.signal!r}")
        if self.count < 1:
            raise ActionError("count must be at least 1")
        if self.do == "partition" and not self.group:
            raise ActionError("partition needs a group of nodes to cut off")
        if self.frame is not None and self.frame < 0:
            raise ActionError("frame must be >= 0")
        if self.do == "reshape" and "shape" not in dict(self.shape):
            raise ActionError("reshape needs a shape")
        if self.shape and self.do != "reshape":
            raise ActionError(f"{', '.join(k for k, _ in self.shape)} belong(s) to a reshape, not to {self.do}")
        if self.do == "links":
            if not self.links:
                raise ActionError(f"links needs some of {', '.join(LINK_KEYS)}")
            if self.group and (len(self.group) != 2 or len(set(self.group)) != 2):
                raise ActionError(f"links takes a pair of two different nodes, got {list(self.group)}")
            try:
                check_link(dict(self.links), "links: ")
            except ValueError as exc:
                raise ActionError(str(exc)) from None
        elif self.links or self.at_s is not None:
            raise ActionError(f"{', '.join(k for k, _ in self.links) or 'at_s'} belong(s) to links, not {self.do}")
        if self.at_s is not None and (self.frame is not None or not self.at_s >= 0):
            raise ActionError("at_s must be >= 0 seconds, and an action has a frame or at_s, not both")

    def describe(self) -> str:
        who = f" {self.node}" if self.node is not None else ""
        extra = f" [{', '.join(map(str, self.group))}]" if self.group else ""
        if self.shape:  # key=value words, read back by cluster/record/shape_check.py
            extra = " " + " ".join(f"{k}={_word(k, v)}" for k, v in self.shape)
        changes = "".join(f" {key} {value:g}" for key, value in self.links)
        when = f" at frame {self.frame}" if self.frame is not None else f" at {self.at_s:g} s" if self.at_s is not None \
            else ""
        return f"{self.do}{who}{changes}{extra}{when}"

    def to_dict(self) -> dict:
        d = {"do": self.do}
        if self.node is not None:
            d["node"] = self.node
        if self.frame is not None:
            d["frame"] = self.frame
        if self.do == "kill" and self.signal != "KILL":
            d["signal"] = self.signal
        if self.count != 1:
            d["count"] = self.count
        if self.group:
            d["pair" if self.do == "links" else "group"] = list(self.group)
        for key, value in self.shape:
            d[key] = [list(p) for p in value] if key == "points" else value
        d.update(self.links)
        if self.at_s is not None:
            d["at_s"] = self.at_s
        return d

    @classmethod
    def from_dict(cls, data: dict, where: str = "action") -> "Action":
        known = {"do", "node", "frame", "signal", "count", "group", "pair", "at_s", *SHAPE_KEYS, *LINK_KEYS}
        unknown = set(data) - known
        if unknown:
            raise ActionError(f"{where}: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
        if "do" not in data:
            raise ActionError(f"{where}: missing key 'do'")
        for key, kinds in (("frame", int), ("count", int), ("signal", str), ("do", str)):
            if key in data and (not isinstance(data[key], kinds) or isinstance(data[key], bool)):
                raise ActionError(f"{where}: {key} must be {kinds.__name__}, got {data[key]!r}")
        for key in ("at_s", *LINK_KEYS):
            if key in data and (not isinstance(data[key], (int, float)) or isinstance(data[key], bool)):
                raise ActionError(f"{where}: {key} must be a number, got {data[key]!r}")
        if "group" in data and "pair" in data:
            raise ActionError(f"{where}: give group (partition) or pair (links), not both")
        group = data.get("pair", data.get("group", ()))
        if not isinstance(group, (list, tuple)) or not all(isinstance(g, int) and not isinstance(g, bool) for g in group):
            raise ActionError(f"{where}: group must be a list of node ids")
        shape = _shape(data, where)
        links = tuple((key, float(data[key])) for key in LINK_KEYS if key in data)
        at_s = float(data["at_s"]) if "at_s" in data else None
        try:
            return cls(do=data["do"], node=data.get("node"), frame=data.get("frame"),
                       signal=data.get("signal", "KILL").upper(), count=data.get("count", 1), group=tuple(group),
                       shape=shape, links=links, at_s=at_s)
        except ActionError as exc:
            raise ActionError(f"{where}: {exc}") from None


def _shape(data: dict, where: str) -> tuple:
    """A reshape's keys of `data`, checked for their types (every node checks
    the shape itself when the entry is applied)."""
    out = []
    for key in SHAPE_KEYS:
        if key not in data:
            continue
        value = data[key]
        if key == "shape":
            ok = isinstance(value, str)
        elif key == "points":
            ok = isinstance(value, (list, tuple)) and all(
                isinstance(p, (list, tuple)) and len(p) == 2 and all(_number(c) for c in p) for p in value)
            value = tuple((float(p[0]), float(p[1])) for p in value) if ok else value
        else:
            ok = _number(value)
            value = float(value) if ok else value
        if not ok:
            what = {"shape": "a string", "points": "a list of [x, y] pairs"}.get(key, "a number")
            raise ActionError(f"{where}: {key} must be {what}, got {value!r}")
        out.append((key, value))
    return tuple(out)


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _word(key: str, value) -> str:
    """A reshape value as one word: points as x,y;x,y;..., numbers by repr (exact)."""
    if key == "points":
        return ";".join(f"{x!r},{y!r}" for x, y in value)
    return repr(value) if isinstance(value, float) else str(value)
