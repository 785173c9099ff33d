"""Raft messages to msgpack bytes and back: the only module that knows the wire.

A message travels as a msgpack array `[tag, field, field, ...]`, its fields
in the dataclass's order.  Entries travel as `[index, term, kind, data]` and
a configuration as the core's own lists (`rafting.raft.codec`: `[voters,
learners]`, then `[[id, "host:port"], ...]` when it carries addresses).
Decoding checks every field's type and refuses anything else with
`CodecError`: bytes from the network are untrusted, and a peer speaking
nonsense must cost us a closed connection, never a crash.

It lives outside the core (rafting/raft/), which imports no msgpack: the
core hands out message objects, and the agent that sends them over the
network turns them into bytes here, with the C msgpack that the hot path
wants.  `CodecError` is the core's own error class, so one `except` covers a
malformed message and a malformed configuration inside one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import msgpack

from rafting.raft.codec import CodecError, decode_config, encode_config
from rafting.raft.codec import expect_int as _int, expect_list as _list
from rafting.raft.messages import (
    AppendEntries,
    AppendEntriesResponse,
    ClusterConfig,
    Entry,
    EntryKind,
    InstallSnapshot,
    InstallSnapshotResponse,
    Message,
    RequestVote,
    RequestVoteResponse,
    TimeoutNow,
)

__all__ = ["CodecError", "decode", "decode_entry", "encode", "encode_entry", "max_append_entries_size"]


# The one table of wire tags.  Tags are never reused.
_TAGS: dict[type[Any], int] = {
    RequestVote: 1,
    RequestVoteResponse: 2,
    AppendEntries: 3,
    AppendEntriesResponse: 4,
    InstallSnapshot: 5,
    InstallSnapshotResponse: 6,
    TimeoutNow: 7,
}
_CLASSES = {tag: cls for cls, tag in _TAGS.items()}
_FIELDS = {cls: tuple(f.name for f in dataclasses.fields(cls)) for cls in _TAGS}


def encode_entry(entry: Entry) -> list[object]:
    return [entry.index, entry.term, int(entry.kind), entry.data]


def _pack_field(value: object) -> object:
    if isinstance(value, ClusterConfig):
        return encode_config(value)
    if isinstance(value, tuple):
        return [encode_entry(e) for e in value]
    return value


def encode(message: Message) -> bytes:
    cls = type(message)
    fields = [_pack_field(getattr(message, name)) for name in _FIELDS[cls]]
    data: bytes = msgpack.packb([_TAGS[cls], *fields], use_bin_type=True)
    return data


# msgpack's worst case per item: a uint64 takes 9 bytes, an array header 5,
# a bin header 5; small enums and tags 1.
_APPEND_HEAD = 1 + 1 + 5 * 9 + 5  # [tag, term, leader, prev index, prev term, [entries], commit]
_ENTRY_HEAD = 1 + 9 + 9 + 1 + 5  # [index, term, kind, data]


def max_append_entries_size(entries: int, data_bytes: int) -> int:
    """The most bytes an AppendEntries with `entries` entries holding
    `data_bytes` of data in all can take on the wire, at any index and term.
    (An index past 65,535 takes 5 bytes, past 2**32 nine: the bound holds
    for all of them.)"""
    return _APPEND_HEAD + entries * _ENTRY_HEAD + data_bytes


# --- decoding -------------------------------------------------------------


def _bool(value: object, what: str) -> bool:
    if type(value) is not bool:
        raise CodecError(f"{what}: expected a boolean, got {value!r:.40}")
    return value


def _bytes(value: object, what: str) -> bytes:
    if type(value) is not bytes:
        raise CodecError(f"{what}: expected bytes, got {type(value).__name__}")
    return value


def decode_entry(value: object) -> Entry:
    index, term, kind, data = _list(value, "entry", 4)
    try:
        kind = EntryKind(_int(kind, "entry kind"))
    except ValueError as exc:
        raise CodecError(f"entry kind: unknown kind {kind!r}") from exc
    return Entry(_int(index, "entry index"), _int(term, "entry term"), kind, _bytes(data, "entry data"))


def _decode_field(name: str, value: object) -> object:
    if name == "entries":
        return tuple(decode_entry(e) for e in _list(value, "entries"))
    if name == "config":
        return decode_config(value)
    if name == "data":
        return _bytes(value, name)
    if name in ("vote_granted", "success", "done", "pre_vote", "transfer"):
        return _bool(value, name)
    return _int(value, name)


def decode(payload: bytes) -> Message:
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated classes
        raise CodecError(f"not msgpack: {exc}") from None
    if type(obj) is not list or not obj:
        raise CodecError("a message is a non-empty msgpack array")
    cls = _CLASSES.get(obj[0]) if type(obj[0]) is int else None
    if cls is None:
        raise CodecError(f"unknown message tag {obj[0]!r:.20}")
    names = _FIELDS[cls]
    if len(obj) != len(names) + 1:
        raise CodecError(f"{cls.__name__}: expected {len(names)} fields, got {len(obj) - 1}")
    message: Message = cls(*(_decode_field(n, v) for n, v in zip(names, obj[1:])))
    return message
