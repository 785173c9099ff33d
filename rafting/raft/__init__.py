"""The Raft core: a pure state machine (see node.py for how to drive it)."""

from rafting.raft.messages import (
    AppendEntries, AppendEntriesResponse, ClusterConfig, Entry, EntryKind, HardState,
    InstallSnapshot, InstallSnapshotResponse, Message, RequestVote, RequestVoteResponse,
    Snapshot, SnapshotMeta, TimeoutNow,
)
from rafting.raft.node import ConfigChangeRefused, EntryTooLarge, NotLeader, RaftNode, Ready, Role
from rafting.raft.settings import RaftSettings

__all__ = [
    "AppendEntries", "AppendEntriesResponse", "ClusterConfig", "ConfigChangeRefused", "Entry", "EntryTooLarge",
    "EntryKind", "HardState", "InstallSnapshot", "InstallSnapshotResponse", "Message", "NotLeader",
    "RaftNode", "RaftSettings", "Ready", "RequestVote", "RequestVoteResponse", "Role", "Snapshot",
    "SnapshotMeta", "TimeoutNow",
]
