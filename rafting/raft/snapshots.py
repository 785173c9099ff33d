"""Snapshots and log compaction (§7): taking one, sending one, installing one.

The application hands the core its state machine as of an applied index
(`compact`); the core drops the log up to it, keeping the snapshot and the
configuration in force there, and the next Ready persists it.
`snapshot_due` is the policy (entries applied since the last one, or bytes
of log held).  A follower that needs entries the leader has compacted away
gets InstallSnapshot instead, in chunks of `snapshot_chunk_bytes`, one per
round trip so that heartbeats are never held up; it keeps the entries after
the snapshot only if its log holds the snapshot's last entry with the same
term, and the Ready tells the shell to restore its state machine from it.
"""

from __future__ import annotations

from rafting.raft.messages import InstallSnapshot, InstallSnapshotResponse, Snapshot, SnapshotMeta
from rafting.raft.progress import Mode, Progress
from rafting.raft.state import NodeState, Role


class Snapshots(NodeState):
    def compact(self, index: int, data: bytes) -> None:
        """The application's state machine as of applied `index` is `data`:
        drop the log up to it (§7).  The next Ready carries the snapshot to
        persist (with `restore` unset)."""
        if not self.log.snapshot_index < index <= self.applied_index:
            raise ValueError(f"can only snapshot applied entries beyond the last snapshot, not {index}")
        config = self.log.config_at(index)
        meta = SnapshotMeta(index, self.log.term_of(index), config)
        self._snapshot = Snapshot(meta, data)
        self.log.compact(meta)
        self._out_snapshot, self._out_restore = self._snapshot, False

    def snapshot_due(self) -> bool:
        """Whether the settings' policy asks the application for a snapshot
        (by applied entries since the last one, or by bytes of log held).

        A leader waits, up to twice those bounds, until every follower heard
        from within an election timeout holds what it has applied: its log
        is the one followers catch up from, and compacting it while they are
        a few entries behind -- as they always are just after a commit --
        cost each of them an InstallSnapshot (all 195 learners of a
        200-agent swarm at every compaction)."""
        s = self.settings
        held = self.applied_index - self.log.snapshot_index
        if held <= 0:
            return False
        size = self.log.data_bytes
        if held >= 2 * s.snapshot_entries or size >= 2 * s.snapshot_log_bytes:
            return True  # a follower that stays behind does not keep the log growing for ever
        if held < s.snapshot_entries and size < s.snapshot_log_bytes:
            return False
        return self.role is not Role.LEADER or not self._followers_behind(self.applied_index)

    def _followers_behind(self, index: int) -> bool:
        """Whether a follower heard from within an election timeout lacks `index`."""
        recent = self.now - self.settings.election_ticks_max
        return any(pr.match < index and pr.heard_at is not None and pr.heard_at >= recent
                   for pr in self.progress.values())

    def _send_snapshot_chunk(self, peer: int, pr: Progress, resend: bool = False) -> None:
        snap = self._snapshot
        assert snap is not None  # a follower needs a snapshot only from a compacted log
        if pr.mode is not Mode.SNAPSHOT or pr.snapshot_index != snap.meta.last_included_index:
            pr.mode = Mode.SNAPSHOT
            pr.inflight.clear()
            pr.snapshot_index = snap.meta.last_included_index
            pr.snapshot_offset = 0
        elif pr.paused and not resend:
            return
        size = self.settings.snapshot_chunk_bytes
        offset = pr.snapshot_offset
        chunk = snap.data[offset : offset + size]
        meta = snap.meta
        self._send(peer, InstallSnapshot(
            self.term, self.id, meta.last_included_index, meta.last_included_term, meta.config,
            offset, chunk, offset + len(chunk) >= len(snap.data)))
        pr.paused = True

    def _on_snapshot_response(self, sender: int, msg: InstallSnapshotResponse) -> None:
        pr = self.progress.get(sender)
        if self.role is not Role.LEADER or pr is None:
            return
        pr.recent_active = True
        pr.heard_at = self.now
        if msg.match_index:
            pr.acknowledge(msg.match_index)
            pr.probe(pr.match + 1)
            self._send_append(sender)
            return
        if pr.mode is Mode.SNAPSHOT:
            pr.snapshot_offset = msg.next_offset
            pr.paused = False
            self._send_snapshot_chunk(sender, pr)

    def _on_install_snapshot(self, sender: int, msg: InstallSnapshot) -> None:
        """§7 InstallSnapshot receiver, chunk by chunk."""
        if self.role is Role.LEADER:
            return
        self._hear_from_leader(sender)
        index, term = msg.last_included_index, msg.last_included_term
        if index <= self.commit_index:
            # We already have all of it; nothing to install.
            self._send(sender, InstallSnapshotResponse(self.term, 0, self.commit_index))
            return
        buf = self._incoming_snapshot
        if msg.offset == 0:
            buf = self._incoming_snapshot = (index, term, bytearray())
        if buf is None or buf[:2] != (index, term) or msg.offset != len(buf[2]):
            have = len(buf[2]) if buf is not None and buf[:2] == (index, term) else 0
            self._send(sender, InstallSnapshotResponse(self.term, have))
            return
        buf[2].extend(msg.data)
        if not msg.done:
            self._send(sender, InstallSnapshotResponse(self.term, len(buf[2])))
            return
        self._incoming_snapshot = None
        snap = Snapshot(SnapshotMeta(index, term, msg.config), bytes(buf[2]))
        # The Ready says: save the snapshot (which drops the log up to it),
        # then truncate, then append.  §7: keep the entries after it only if
        # our log holds its last entry with the same term.
        if self.log.term_at(index) == term:
            self._out_entries = [e for e in self._out_entries if e.index > index]
            if self._out_truncate is not None and self._out_truncate <= index:
                # This batch also truncated at t <= index (a new leader's
                # suffix, then its snapshot, in one Ready): the disk still
                # holds the old entry at `index`, so saving the snapshot
                # discards its whole log; what remains to drop starts after
                # the snapshot.  Truncating at t would cut into it.
                self._out_truncate = index + 1
        else:
            self._out_entries = []
            self._out_truncate = index + 1
            self.stable_index = index
        self.log.compact(snap.meta)
        self._snapshot = snap
        self._out_snapshot, self._out_restore = snap, True
        self._set_commit(index)
        self.applied_index = index
        self._end_abstention_if_caught_up(index)  # the leader's log, through `index`
        self._send(sender, InstallSnapshotResponse(self.term, len(snap.data), index))
