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
import operator
from collections.abc import Callable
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


def _encode_entries(entries: tuple[Entry, ...]) -> list[list[object]]:
    return [[e.index, e.term, int(e.kind), e.data] for e in entries]


def _encode_config_field(config: ClusterConfig) -> object:
    return encode_config(config)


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
# Every node encodes and decodes a message or two per frame, and field by
# field, by name, that was a third of a learner's own work: what each field
# needs is worked out once per class, from its declared type.
_GETTERS = {cls: operator.attrgetter(*names) for cls, names in _FIELDS.items()}
_PACKED: dict[type[Any], tuple[tuple[int, Callable[[Any], object]], ...]] = {
    cls: tuple((i, _encode_config_field if f.type == "ClusterConfig" else _encode_entries)
               for i, f in enumerate(dataclasses.fields(cls))
               if f.type == "ClusterConfig" or str(f.type).startswith("tuple"))
    for cls in _TAGS
}


def encode_entry(entry: Entry) -> list[object]:
    return [entry.index, entry.term, int(entry.kind), entry.data]


def encode(message: Message) -> bytes:
    """[tag, field, ...]: the fields in the dataclass's order, entries as
    lists, a configuration as the core's lists."""
    cls = type(message)
    got = _GETTERS[cls](message)
    fields = list(got) if len(_FIELDS[cls]) > 1 else [got]
    for i, pack in _PACKED[cls]:
        fields[i] = pack(fields[i])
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


def _field_decoder(name: str) -> Callable[[object], object]:
    """How the field called `name` is read and checked."""
    if name == "entries":
        return lambda value: tuple(decode_entry(e) for e in _list(value, "entries"))
    if name == "config":
        return decode_config
    if name == "data":
        return lambda value: _bytes(value, name)
    if name in ("vote_granted", "success", "done", "pre_vote", "transfer"):
        return lambda value: _bool(value, name)
    return lambda value: _int(value, name)


_DECODERS = {cls: tuple(_field_decoder(name) for name in names) for cls, names in _FIELDS.items()}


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
    decoders = _DECODERS[cls]
    if len(obj) != len(decoders) + 1:
        raise CodecError(f"{cls.__name__}: expected {len(decoders)} fields, got {len(obj) - 1}")
    message: Message = cls(*[read(v) for read, v in zip(decoders, obj[1:])])
    return message
