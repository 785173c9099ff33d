"""The errors the network layer declares.

Everything that untrusted bytes can provoke -- a bad frame, a failed
handshake, a payload the application rejects -- surfaces as one of these,
so the layer above catches `NetError` and nothing broader.  Each error ends
one connection, never the node.
"""

from __future__ import annotations


class NetError(Exception):
    """Base class of every error this package raises on purpose."""


class FrameError(NetError):
    """The byte stream does not hold well-formed frames: an absurd length
    prefix, a frame larger than the configured maximum, or a stream that
    ended in the middle of a frame."""


class HandshakeError(NetError):
    """The opening dialog of a connection failed: malformed handshake frame,
    wrong protocol version, wrong cluster id, wrong token, unexpected node.
    `reason` is the one-line explanation that is logged (and, by a server,
    sent to the client before it hangs up)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class ProtocolError(NetError):
    """A frame arrived intact but its content is unacceptable.  Raised by
    this package for malformed admin frames, and by the application's
    `on_message` callback (e.g. the Raft codec failing to decode a payload)
    to ask the transport to drop the connection that carried it."""


class BindError(NetError):
    """The transport could not listen on its address (port busy, address
    not local, ...).  The message names the address."""


class AdminError(NetError):
    """An admin request failed on the client side: the node is unreachable,
    refused the handshake, hung up, or did not answer in time."""
