"""The handshake: the first frames of every connection.

Four frames, each a msgpack map (see `packing`), held to a small size:

    client -> server  hello      {type, version, cluster, role, node, nonce}
    server -> client  challenge  {type, version, node, nonce, mac}
    client -> server  auth       {type, mac}
    server -> client  ok         {type}
    either side       reject     {type, reason}      (then hangs up)

`role` is "peer" (a Raft node; `node` is its id) or "admin" (a client of the
admin RPC; `node` is nil).  Both nonces are fresh random bytes, so every
proof is new.  Each side proves that it knows the cluster token by an
HMAC-SHA256, keyed by the token, over the whole transcript -- protocol
version, cluster id, the client's role and id, the server's id and both
nonces -- under a different label for each direction, so a proof can never
be replayed into another connection or reflected back in the other
direction.  Proofs are compared with `hmac.compare_digest`.  The server
proves first, which lets the client tell "wrong token" from "wrong peer"
when its own proof would be refused.

The handshake authenticates; it does not encrypt.  Nodes listen on loopback
unless told otherwise (DESIGN.md, Reliability).

Parsing is pure (`decode_*`, `mac`); the two coroutines drive the dialog over
any object with `read_frame() -> bytes | None`, `write_frame(bytes)` and
`drain()`, so it can be fuzzed without sockets.  Every failure is a
`HandshakeError` whose `reason` is the one line the caller logs.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
from dataclasses import dataclass
from typing import Any, NoReturn, Protocol, TypeVar

from rafting.net.errors import FrameError, HandshakeError
from rafting.net.packing import pack_map, pack_value, unpack_map

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
HANDSHAKE_MAX_FRAME_SIZE = 1024  # bytes; a handshake frame is ~100
NONCE_SIZE = 16
MAC_SIZE = hashlib.sha256().digest_size
ROLE_PEER = "peer"
ROLE_ADMIN = "admin"
ROLES = (ROLE_PEER, ROLE_ADMIN)
MAX_CLUSTER_ID_LEN = 128
MAX_NODE_ID = 2**63 - 1
MAX_REASON_LEN = 200

_DOMAIN = b"rafting-net-handshake"
_SERVER_PROOF = b"server"
_CLIENT_PROOF = b"client"
WRONG_TOKEN = "authentication failed (wrong cluster token?)"


class FrameChannel(Protocol):
    async def read_frame(self) -> bytes | None: ...
    def write_frame(self, payload: bytes) -> None: ...
    async def drain(self) -> None: ...


@dataclass(frozen=True, slots=True)
class Hello:
    cluster_id: str
    role: str
    node_id: int | None
    nonce: bytes
    version: int = PROTOCOL_VERSION

    def encode(self) -> bytes:
        return pack_map({"type": "hello", "version": self.version, "cluster": self.cluster_id,
                         "role": self.role, "node": self.node_id, "nonce": self.nonce})


@dataclass(frozen=True, slots=True)
class Challenge:
    node_id: int
    nonce: bytes
    mac: bytes
    version: int = PROTOCOL_VERSION

    def encode(self) -> bytes:
        return pack_map({"type": "challenge", "version": self.version, "node": self.node_id,
                         "nonce": self.nonce, "mac": self.mac})


@dataclass(frozen=True, slots=True)
class Auth:
    mac: bytes

    def encode(self) -> bytes:
        return pack_map({"type": "auth", "mac": self.mac})


@dataclass(frozen=True, slots=True)
class Ok:
    def encode(self) -> bytes:
        return pack_map({"type": "ok"})


@dataclass(frozen=True, slots=True)
class Reject:
    reason: str

    def encode(self) -> bytes:
        return pack_map({"type": "reject", "reason": self.reason[:MAX_REASON_LEN]})


HandshakeMessage = Hello | Challenge | Auth | Ok | Reject


# ---------------------------------------------------------------- parsing

def _get(m: dict[str, Any], key: str, kind: type | tuple[type, ...], what: str) -> Any:
    if key not in m:
        raise HandshakeError(f"malformed {what}: missing {key!r}")
    v = m[key]
    # `type(v) is` rather than isinstance: a msgpack bool must not pass for an int.
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if type(v) not in kinds:
        raise HandshakeError(f"malformed {what}: {key!r} is {type(v).__name__}")
    return v


def _node_id(m: dict[str, Any], what: str, optional: bool) -> int | None:
    v: int | None = _get(m, "node", (int, type(None)) if optional else int, what)
    if v is not None and not 0 <= v <= MAX_NODE_ID:
        raise HandshakeError(f"malformed {what}: node id {v} out of range")
    return v


def _nonce(m: dict[str, Any], what: str) -> bytes:
    v: bytes = _get(m, "nonce", bytes, what)
    if len(v) != NONCE_SIZE:
        raise HandshakeError(f"malformed {what}: nonce of {len(v)} bytes")
    return v


def _mac(m: dict[str, Any], what: str) -> bytes:
    v: bytes = _get(m, "mac", bytes, what)
    if len(v) != MAC_SIZE:
        raise HandshakeError(f"malformed {what}: mac of {len(v)} bytes")
    return v


def _version(m: dict[str, Any], what: str) -> int:
    v: int = _get(m, "version", int, what)
    if v != PROTOCOL_VERSION:
        raise HandshakeError(
            f"protocol version {v} not supported (this node speaks {PROTOCOL_VERSION})")
    return v


def decode(frame: bytes) -> HandshakeMessage:
    """Parse one handshake frame.  Raises only `HandshakeError`.  The version
    is checked before the other fields of a hello or challenge, so a peer of
    another version gets "wrong version", not "malformed"."""
    m = unpack_map(frame, HandshakeError, "handshake frame")
    kind = _get(m, "type", str, "handshake frame")
    what = f"handshake {kind!r:.20}"
    if kind == "hello":
        _version(m, what)
        cluster = _get(m, "cluster", str, what)
        if len(cluster) > MAX_CLUSTER_ID_LEN:
            raise HandshakeError(f"malformed {what}: cluster id of {len(cluster)} characters")
        role = _get(m, "role", str, what)
        if role not in ROLES:
            raise HandshakeError(f"malformed {what}: unknown role {role!r:.20}")
        node = _node_id(m, what, optional=True)
        if (node is None) != (role == ROLE_ADMIN):
            raise HandshakeError(f"malformed {what}: role {role} with node {node}")
        return Hello(cluster, role, node, _nonce(m, what))
    if kind == "challenge":
        _version(m, what)
        node_id = _node_id(m, what, optional=False)
        assert node_id is not None  # not optional: _get refused nil
        return Challenge(node_id, _nonce(m, what), _mac(m, what))
    if kind == "auth":
        return Auth(_mac(m, what))
    if kind == "ok":
        return Ok()
    if kind == "reject":
        reason = _get(m, "reason", str, what)
        return Reject(reason[:MAX_REASON_LEN].replace("\n", " "))
    raise HandshakeError(f"malformed handshake frame: unknown type {kind!r:.20}")


def _token_bytes(token: str | bytes) -> bytes:
    key = token.encode() if isinstance(token, str) else bytes(token)
    if not key:
        raise ValueError("the cluster token must not be empty")
    return key


def mac(token: str | bytes, label: bytes, hello: Hello, server_node: int, server_nonce: bytes) -> bytes:
    """HMAC-SHA256 of the transcript, keyed by the cluster token."""
    transcript = pack_value(
        [_DOMAIN, label, hello.version, hello.cluster_id, hello.role, hello.node_id,
         server_node, hello.nonce, server_nonce])
    return hmac.new(_token_bytes(token), transcript, hashlib.sha256).digest()


# ---------------------------------------------------------------- dialog

async def _read(ch: FrameChannel, expecting: str) -> HandshakeMessage:
    try:
        frame = await ch.read_frame()
    except FrameError as e:
        raise HandshakeError(f"bad handshake frame: {e}") from None
    if frame is None:
        raise HandshakeError(f"connection closed while waiting for {expecting}")
    return decode(frame)


async def _reject(ch: FrameChannel, reason: str) -> None:
    """Tell the other side why, best effort; it is about to be hung up on."""
    try:
        ch.write_frame(Reject(reason).encode())
        await ch.drain()
    except (OSError, FrameError):
        pass


async def _refuse(ch: FrameChannel, reason: str) -> NoReturn:
    await _reject(ch, reason)
    raise HandshakeError(reason)


_M = TypeVar("_M", Hello, Challenge, Auth, Ok)


async def _expect(ch: FrameChannel, cls: type[_M], expecting: str, other: str) -> _M:
    """The next message, which must be a `cls`.  The other side's Reject ends
    the handshake with its reason; anything else wrong is refused back."""
    try:
        msg = await _read(ch, expecting)
    except HandshakeError as e:
        await _refuse(ch, e.reason)
    if isinstance(msg, Reject):
        raise HandshakeError(f"refused by {other}: {msg.reason}")
    if not isinstance(msg, cls):
        await _refuse(ch, f"expected {expecting}, got {type(msg).__name__.lower()}")
    return msg


async def server_handshake(ch: FrameChannel, *, cluster_id: str, token: str | bytes,
                           node_id: int, admin_allowed: bool) -> Hello:
    """Accepting side.  Returns the client's verified hello."""
    _token_bytes(token)
    try:
        msg = await _read(ch, "hello")
        if not isinstance(msg, Hello):
            raise HandshakeError(f"expected hello, got {type(msg).__name__.lower()}")
        if msg.cluster_id != cluster_id:
            raise HandshakeError(f"wrong cluster id {msg.cluster_id!r} (this is {cluster_id!r})")
        if msg.role == ROLE_ADMIN and not admin_allowed:
            raise HandshakeError("admin connections are not served here")
        if msg.node_id == node_id:
            raise HandshakeError(f"client claims this node's own id {node_id}")
    except HandshakeError as e:
        await _reject(ch, e.reason)
        raise
    nonce = secrets.token_bytes(NONCE_SIZE)
    ch.write_frame(Challenge(node_id, nonce, mac(token, _SERVER_PROOF, msg, node_id, nonce)).encode())
    await ch.drain()
    reply = await _expect(ch, Auth, "auth", "client")
    if not hmac.compare_digest(reply.mac, mac(token, _CLIENT_PROOF, msg, node_id, nonce)):
        await _refuse(ch, WRONG_TOKEN)
    ch.write_frame(Ok().encode())
    return msg


async def client_handshake(ch: FrameChannel, *, cluster_id: str, token: str | bytes, role: str,
                           node_id: int | None, expect_node: int | None = None) -> int:
    """Connecting side.  Returns the server's node id (checked against
    `expect_node` when given)."""
    _token_bytes(token)
    if role not in ROLES or (node_id is None) != (role == ROLE_ADMIN):
        raise ValueError(f"role {role!r} with node id {node_id!r}")
    hello = Hello(cluster_id, role, node_id, secrets.token_bytes(NONCE_SIZE))
    ch.write_frame(hello.encode())
    await ch.drain()
    msg = await _expect(ch, Challenge, "challenge", "server")
    if not hmac.compare_digest(msg.mac, mac(token, _SERVER_PROOF, hello, msg.node_id, msg.nonce)):
        await _refuse(ch, WRONG_TOKEN)
    if expect_node is not None and msg.node_id != expect_node:
        await _refuse(ch, f"address is node {msg.node_id}, expected node {expect_node}")
    ch.write_frame(Auth(mac(token, _CLIENT_PROOF, hello, msg.node_id, msg.nonce)).encode())
    await ch.drain()
    verdict = await _read(ch, "verdict")
    if isinstance(verdict, Reject):
        raise HandshakeError(f"refused by server: {verdict.reason}")
    if not isinstance(verdict, Ok):
        raise HandshakeError(f"expected ok, got {type(verdict).__name__.lower()}")
    return msg.node_id
