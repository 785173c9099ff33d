"""One framed record: a checked header, then the payload it describes.

    +-----------+-------------+-------------+------------------+
    | length u32| crc32(payl.)| crc32(hdr8) | payload (length) |
    +-----------+-------------+-------------+------------------+
      little-endian, 12-byte header

The header carries its own CRC (over its first 8 bytes) so that a damaged
length is recognised as damage: without it, a bit flip that makes a length
point past the end of the file would look exactly like a torn final write and
recovery would quietly cut off records that were durable.  With it, "the
bytes end inside a record whose header is sound" can only mean an unfinished
write.  The same framing is used by the log segments and by the files that
are replaced atomically (hard state, snapshot).
"""

from __future__ import annotations

import enum
import struct
import zlib

_LEN_CRC = struct.Struct("<II")
_HEADER_CRC = struct.Struct("<I")
HEADER_SIZE = _LEN_CRC.size + _HEADER_CRC.size


def frame(payload: bytes) -> bytes:
    head = _LEN_CRC.pack(len(payload), zlib.crc32(payload))
    return head + _HEADER_CRC.pack(zlib.crc32(head)) + payload


class Outcome(enum.Enum):
    OK = "ok"
    SHORT_HEADER = "short header"
    BAD_HEADER = "header CRC mismatch"
    SHORT_PAYLOAD = "short payload"
    BAD_PAYLOAD = "payload CRC mismatch"


def read_frame(buf: bytes | memoryview, offset: int) -> tuple[Outcome, memoryview | None, int]:
    """Read the record at `offset`.  Returns (outcome, payload, end) where
    `end` is where the record ends by its header (meaningful once the header
    is sound) and `payload` is set only when the outcome is OK."""
    view = memoryview(buf)
    size = len(view)
    if size - offset < HEADER_SIZE:
        return Outcome.SHORT_HEADER, None, size
    length, payload_crc = _LEN_CRC.unpack_from(view, offset)
    (header_crc,) = _HEADER_CRC.unpack_from(view, offset + _LEN_CRC.size)
    if zlib.crc32(view[offset : offset + _LEN_CRC.size]) != header_crc:
        return Outcome.BAD_HEADER, None, size
    start = offset + HEADER_SIZE
    end = start + length
    if end > size:
        return Outcome.SHORT_PAYLOAD, None, end
    payload = view[start:end]
    if zlib.crc32(payload) != payload_crc:
        return Outcome.BAD_PAYLOAD, None, end
    return Outcome.OK, payload, end
