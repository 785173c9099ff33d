"""Length-prefixed frames: the unit the network layer moves.

A frame on the wire is a 4-byte big-endian unsigned length followed by that
many bytes of payload; the payload is opaque here.  TCP delivers a byte
stream, not messages, so a frame may arrive split at any byte boundary and
one read may hold several frames: `FrameDecoder` is an incremental, sans-I/O
parser (bytes in, whole payloads out) in the manner of h11.

A peer controls the length prefix, so the decoder checks it against a
maximum *before* buffering anything for it: a hostile 4 GiB prefix costs four
bytes of memory and raises `FrameError`, never an allocation.  Once a decoder
has raised it stays failed: after a bad prefix the stream has no frame
boundaries left to trust, and the connection must be dropped.  (Frames that
precede a bad length in the same chunk are still returned; the error is then
raised by the next `feed`, and shown by `failed` at once.)
"""

from __future__ import annotations

import logging
import struct

from rafting.net.errors import FrameError

log = logging.getLogger(__name__)

HEADER = struct.Struct(">I")
HEADER_SIZE = HEADER.size
DEFAULT_MAX_FRAME_SIZE = 16 * 1024 * 1024  # 16 MiB
# The wire format cannot express more than this, whatever the configuration.
WIRE_MAX_FRAME_SIZE = 2**32 - 1


def _check_max(max_frame_size: int) -> int:
    if not isinstance(max_frame_size, int) or not 0 <= max_frame_size <= WIRE_MAX_FRAME_SIZE:
        raise ValueError(f"max_frame_size must be an int in [0, 2**32-1], got {max_frame_size!r}")
    return max_frame_size


def encode_frame(payload: bytes, max_frame_size: int = DEFAULT_MAX_FRAME_SIZE) -> bytes:
    """The frame carrying `payload`.  Refusing to *send* a frame the peer
    would refuse to *receive* turns a remote disconnect into a local error."""
    n = len(payload)
    if n > max_frame_size:
        raise FrameError(f"payload of {n} bytes exceeds the maximum frame size {max_frame_size}")
    return HEADER.pack(n) + payload


class FrameDecoder:
    """Incremental decoder: `feed(data)` returns the payloads completed by
    `data`, in order, and keeps any partial frame for the next call."""

    __slots__ = ("_buf", "_need", "_max", "_failed")

    def __init__(self, max_frame_size: int = DEFAULT_MAX_FRAME_SIZE):
        self._max = _check_max(max_frame_size)
        self._buf = bytearray()
        self._need: int | None = None  # payload length of the frame in progress, once its header is in
        self._failed: FrameError | None = None

    @property
    def max_frame_size(self) -> int:
        return self._max

    @max_frame_size.setter
    def max_frame_size(self, value: int) -> None:
        # Handshake frames are held to a small limit; the connection raises it
        # once the peer has authenticated.  Applies to frames not yet started.
        self._max = _check_max(value)

    @property
    def failed(self) -> FrameError | None:
        """The error that ended this stream, if any (raised by the next feed)."""
        return self._failed

    @property
    def buffered(self) -> int:
        """Bytes held of a frame not yet complete (0 at a frame boundary).
        Non-zero when the stream ends means the last frame was truncated."""
        return len(self._buf) + (HEADER_SIZE if self._need is not None else 0)

    def feed(self, data: bytes) -> list[bytes]:
        if self._failed is not None:
            raise self._failed
        self._buf += data
        buf = self._buf
        frames: list[bytes] = []
        pos = 0
        end = len(buf)
        while True:
            if self._need is None:
                if end - pos < HEADER_SIZE:
                    break
                (n,) = HEADER.unpack_from(buf, pos)
                if n > self._max:
                    self._failed = FrameError(
                        f"frame length {n} exceeds the maximum frame size {self._max}"
                    )
                    del buf[:]
                    if frames:  # deliver what came before the bad length; fail next time
                        return frames
                    raise self._failed
                pos += HEADER_SIZE
                self._need = n
            n = self._need
            if end - pos < n:
                break
            frames.append(bytes(buf[pos : pos + n]))
            pos += n
            self._need = None
        if pos:
            del buf[:pos]
        return frames
