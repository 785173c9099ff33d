"""The settings of the network layer, in one place (STYLE.md, "settings live once").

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

from dataclasses import dataclass

from rafting.net.framing import DEFAULT_MAX_FRAME_SIZE


@dataclass(frozen=True, slots=True)
class NetConfig:
    max_frame_size: int = DEFAULT_MAX_FRAME_SIZE
    queue_messages: int = 1024  # per-peer outgoing queue bound, in messages
    queue_bytes: int = 64 * 1024 * 1024  # ... and in payload bytes
    batch_bytes: int = 256 * 1024  # written per syscall batch, at most (plus one message)
    connect_timeout: float = 1.0  # s, TCP connect
    handshake_timeout: float = 2.0  # s, the whole handshake, either side
    backoff_min: float = 0.010  # s
    backoff_max: float = 0.100  # s
    refused_backoff: float = 1.0  # s, after the peer refused our handshake
    read_chunk: int = 256 * 1024  # bytes per read()
    # Strangers (connections not yet authenticated): rafting/net/listener.py.
    max_unauthenticated: int = 256  # in all; past it the node stops accepting for a while
    max_unauthenticated_per_host: int = 64  # from one source address; past it newcomers are closed
    fd_reserve: int = 64  # descriptors always left free for storage: no accept() eats into them
    accept_backoff: float = 0.05  # s without accepting after EMFILE/ENFILE/ENOMEM
    shed_batch: int = 16  # oldest strangers closed when out of descriptors or memory

    def __post_init__(self) -> None:
        if self.queue_messages < 1 or self.queue_bytes < 1:
            raise ValueError("queue bounds must be positive")
        if not 0 < self.backoff_min <= self.backoff_max:
            raise ValueError("need 0 < backoff_min <= backoff_max")
        if self.max_unauthenticated < 1 or self.max_unauthenticated_per_host < 1 or self.fd_reserve < 0:
            raise ValueError("max_unauthenticated(_per_host) must be positive and fd_reserve >= 0")
