"""The settings of the network layer, in one place (STYLE.md, "settings live once").

`NetSettings` is the `[net]` table of a settings or scenario file and the
`--net-...` options' source: each field's docstring is its help text and its
`unit` (metadata) its unit, so nothing repeats them (rafting/settings.py).
Durations are in seconds, as asyncio takes them.

A partition is the other way a peer goes away: its kernel closes nothing,
and what we sent it is retransmitted with a delay that doubles each time (to
two minutes), so a connection that outlived a long cut would stay silent
for seconds after the heal.  `stall_timeout` closes such a connection
instead; the link then dials anew, each attempt bounded by
`connect_timeout`, and reaches the peer within about the larger of the two
(plus `backoff_max`) once the network is back.  A peer that is merely slow
is not closed: its kernel acknowledges for it, until its receive buffer is
full.

The reconnect backoff is what bounds how soon a restarted peer is reachable
again: the first attempt after losing a long-lived connection is immediate,
then the delay doubles from `backoff_min` up to `backoff_max`, so a peer that
comes back is reconnected within about `backoff_max` of its return.  (A
connection lost within a second of being made backs off too, so a peer that
accepts and drops us at once cannot make us spin.)
A peer that *refuses* the handshake is misconfigured rather than restarting,
so it is retried only every `refused_backoff` (and logged once per reason).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rafting.net.framing import DEFAULT_MAX_FRAME_SIZE

S = {"unit": "s"}
BYTES = {"unit": "bytes"}


@dataclass(frozen=True, slots=True)
class NetSettings:
    max_frame_size: int = field(default=DEFAULT_MAX_FRAME_SIZE, metadata=BYTES)
    """The largest frame a node sends or accepts; an AppendEntries carrying the
    largest entry must fit (checked with [raft] max_entry_bytes)."""
    queue_messages: int = 1024
    """Outgoing queue bound per peer, in messages (the oldest are dropped past it)."""
    queue_bytes: int = field(default=64 * 1024 * 1024, metadata=BYTES)
    """... and in payload bytes."""
    queue_bytes_total: int = field(default=256 * 1024 * 1024, metadata=BYTES)
    """Outgoing queues of all peers together, in payload bytes: past it the
    slowest learners lose their oldest messages first (rafting/net/budget.py)."""
    batch_bytes: int = field(default=256 * 1024, metadata=BYTES)
    """Written per syscall batch, at most (plus one message)."""
    connect_timeout: float = field(default=1.0, metadata=S)
    """TCP connect timeout."""
    stall_timeout: float = field(default=1.0, metadata=S)
    """An outgoing connection whose data stays unacknowledged this long is
    closed and dialled anew (TCP_USER_TIMEOUT; 0: the kernel's own), so a
    peer is reached again within about this once a partition heals, not
    after TCP's retransmission backoff."""
    handshake_timeout: float = field(default=2.0, metadata=S)
    """The whole handshake, either side."""
    backoff_min: float = field(default=0.010, metadata=S)
    """First reconnect delay after a lost connection (doubling from here)."""
    backoff_max: float = field(default=0.100, metadata=S)
    """Longest reconnect delay: a restarted peer is reached within about this."""
    dials_in_flight: int = 16
    """Outgoing connection attempts (connect and handshake) to learners under
    way at once; more wait their turn (a new leader dials all its learners
    as it takes over).  A voter's link never waits."""
    refused_backoff: float = field(default=1.0, metadata=S)
    """Retry delay after a peer refused our handshake (misconfigured, not restarting)."""
    read_chunk: int = field(default=256 * 1024, metadata=BYTES)
    """Bytes asked of each read()."""
    # Strangers (connections not yet authenticated): rafting/net/listener.py.
    max_unauthenticated: int = 256
    """Connections not yet authenticated, in all; past it the node stops accepting for a while."""
    max_unauthenticated_per_host: int = 64
    """... from one source address; past it newcomers are closed."""
    fd_reserve: int = 64
    """File descriptors always left free for storage: no accept() eats into them."""
    accept_backoff: float = field(default=0.05, metadata=S)
    """Time without accepting after EMFILE/ENFILE/ENOMEM."""
    shed_batch: int = 16
    """Oldest strangers closed at once when out of descriptors or memory."""

    def __post_init__(self) -> None:
        if self.max_frame_size < 1 or self.read_chunk < 1 or self.batch_bytes < 1:
            raise ValueError(f"max_frame_size, read_chunk and batch_bytes must be >= 1, got {self.max_frame_size}, "
                             f"{self.read_chunk}, {self.batch_bytes}")
        if self.queue_messages < 1 or self.queue_bytes < 1:
            raise ValueError(f"queue_messages and queue_bytes must be >= 1, got {self.queue_messages}, "
                             f"{self.queue_bytes}")
        if self.queue_bytes_total < 1:
            raise ValueError(f"queue_bytes_total must be >= 1, got {self.queue_bytes_total}")
        if not 0 < self.backoff_min <= self.backoff_max:
            raise ValueError(f"need 0 < backoff_min <= backoff_max, got {self.backoff_min}, {self.backoff_max}")
        if self.stall_timeout < 0:
            raise ValueError(f"stall_timeout must be >= 0 (0: the kernel's own), got {self.stall_timeout}")
        timeouts = ("connect_timeout", "handshake_timeout", "refused_backoff", "accept_backoff")
        if not all(getattr(self, name) > 0 for name in timeouts):
            raise ValueError(f"{', '.join(timeouts)} must be > 0, got "
                             f"{', '.join(str(getattr(self, name)) for name in timeouts)}")
        if self.max_unauthenticated < 1 or self.max_unauthenticated_per_host < 1 or self.shed_batch < 1:
            raise ValueError(f"max_unauthenticated, max_unauthenticated_per_host and shed_batch must be >= 1, got "
                             f"{self.max_unauthenticated}, {self.max_unauthenticated_per_host}, {self.shed_batch}")
        if self.dials_in_flight < 1:
            raise ValueError(f"dials_in_flight must be >= 1, got {self.dials_in_flight}")
        if self.fd_reserve < 0:
            raise ValueError(f"fd_reserve must be >= 0, got {self.fd_reserve}")
