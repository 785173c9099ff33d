"""rafting.net: the asyncio transport of one node -- framing, authenticated
peer connections, the admin RPC.  Payloads are opaque bytes; no Raft
decision is made here (see transport.py for the theory of operation)."""

from rafting.net.admin import AdminClient, admin_request, admin_request_sync
from rafting.net.errors import (AdminError, BindError, FrameError, HandshakeError, NetError,
                                ProtocolError)
from rafting.net.framing import DEFAULT_MAX_FRAME_SIZE, FrameDecoder, encode_frame
from rafting.net.handshake import PROTOCOL_VERSION
from rafting.net.peer_link import PeerStats
from rafting.net.settings import NetSettings
from rafting.net.transport import Transport

__all__ = [
    "AdminClient", "AdminError", "BindError", "DEFAULT_MAX_FRAME_SIZE", "FrameDecoder",
    "FrameError", "HandshakeError", "NetError", "NetSettings", "PROTOCOL_VERSION", "PeerStats",
    "ProtocolError", "Transport", "admin_request", "admin_request_sync", "encode_frame",
]
