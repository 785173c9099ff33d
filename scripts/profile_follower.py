"""What one learner spends per frame, measured in one process, without the
network or the event loop: the part of bench_follower.py's figure that is
the node's own work on each committed frame.

    PYTHONPATH=$PWD python scripts/profile_follower.py [--agents 100] [--frames 300] [--cprofile FILE]

A leader -- the real Raft core (rafting/raft/) with its log in memory and the
real swarm, sole voter of a swarm of `agents` -- proposes one step a frame
(leader control, as `up` runs by default); what it sends to the last agent,
a learner, is encoded with the real codec and handed to a real AgentNode
(its disk storage with fsync, its state machine, applied.csv and
positions.csv, its telemetry) as its transport would hand it over, and the
learner's answers go back to the leader the same way.  The learner's part
-- decoding, stepping, persisting, applying, writing its rows, encoding its
answers -- is timed on the process's CPU clock (time.process_time), the
leader's not.  Left out, and in bench_follower.py's figure: reading and
writing the sockets, the event loop, the ticker and the frame pacer's
wake-ups, status polls.  `--cprofile FILE` profiles the learner's part
alone (pstats format).  Prints one JSON object.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import random
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

from rafting import node_cli  # noqa: E402
from rafting.agent.build import open_node  # noqa: E402
from rafting.driver import ReadyDriver  # noqa: E402
from rafting.formation import Swarm, init_command  # noqa: E402
from rafting.raft import ClusterConfig, EntryKind, RaftNode  # noqa: E402
from rafting.raft_wire import decode, encode  # noqa: E402
from rafting.storage.memory import MemoryStorage  # noqa: E402


class LeaderMachine:
    def __init__(self, swarm: Swarm) -> None:
        self.swarm = swarm

    def apply(self, entries) -> None:
        for e in entries:
            if e.kind is EntryKind.NORMAL:
                self.swarm.apply(e.data)

    def restore(self, snapshot) -> None:
        raise AssertionError("the leader is never sent a snapshot")

    def snapshot(self) -> bytes:
        return self.swarm.snapshot()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--fsync", choices=("always", "never"), default="always")
    ap.add_argument("--cprofile", type=Path, help="write a profile of the learner's part here")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="profile-follower-"))
    learner_id = args.agents - 1
    cli = node_cli.build_parser().parse_args(["--id", str(learner_id), "--agents", str(args.agents), "--voters", "1",
                                              "--fsync", args.fsync])
    settings = node_cli.load_settings(cli)
    learner = open_node(learner_id, settings, tmp / "learner", "token", founders={}, join=False,
                        started=time.monotonic(), stop=lambda code: None)
    ids = frozenset(range(args.agents))
    leader = RaftNode(0, settings.raft.in_ticks(), random.Random(1),
                      initial_config=ClusterConfig(frozenset({0}), ids - {0}))
    swarm = Swarm(settings.formation)
    inbox: list[tuple[int, bytes]] = []  # (to, bytes) the learner sent
    to_learner: list[bytes] = []  # what the leader sent it

    class LeaderWire:
        def send(self, to: int, message) -> None:
            if to == learner_id:  # the other learners are not there
                to_learner.append(encode(message))

    leader_driver = ReadyDriver(leader, MemoryStorage(), LeaderWire(), LeaderMachine(swarm))
    learner.net.send = lambda to, data: inbox.append((to, data))  # what the learner answers
    profile = cProfile.Profile(time.process_time) if args.cprofile else None
    spent = 0.0
    frames_timed = 0

    def learner_turn() -> None:
        """Deliver what the leader sent, as the transport would; one Ready per message."""
        nonlocal spent
        while to_learner:
            payload = to_learner.pop(0)
            t0 = time.process_time()
            if profile is not None:
                profile.enable()
            learner._process_scheduled = True  # what _schedule does, without an event loop
            learner._on_message(0, payload)
            learner.process()
            if profile is not None:
                profile.disable()
            spent += time.process_time() - t0
        while inbox:
            _, data = inbox.pop(0)
            leader.step(learner_id, decode(data))

    def leader_turn(ticks: int = 0) -> None:
        for _ in range(ticks):
            leader.tick()
        leader_driver.process()

    try:
        for _ in range(10000):  # an election timeout of ticks, then the no-op
            if leader.role.name == "LEADER" and leader.term_started:
                break
            leader_turn(ticks=1)
            learner_turn()
        else:
            raise SystemExit("the leader never began its term")
        leader.propose(init_command(sorted(ids), settings=swarm.settings))
        leader_turn()
        learner_turn()
        leader_turn()
        learner_turn()
        warmup = 20
        per_frame: list[float] = []
        for frame in range(args.frames + warmup):
            if frame == warmup:
                spent, first = 0.0, learner.machine.swarm.frame
            before = spent
            leader.propose(swarm.next_step_command())
            leader_turn()
            learner_turn()   # the entry
            leader_turn()    # its acknowledgement; the commit
            learner_turn()
            leader_turn(ticks=10)  # the rest of the frame: 100 ms of ticks (heartbeats, the commit's news)
            learner_turn()
            leader_turn()
            learner_turn()
            if frame >= warmup:
                per_frame.append(spent - before)
        frames_timed = learner.machine.swarm.frame - first
    finally:
        learner.storage.close()
        learner.machine.close()
        learner.telemetry.close()
        shutil.rmtree(tmp, ignore_errors=True)
    if profile is not None:
        profile.dump_stats(args.cprofile)
    print(json.dumps({
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "agents": args.agents, "fsync": args.fsync, "frames_timed": frames_timed,
        "learner_cpu_ms_per_frame": round(1000 * spent / frames_timed, 3) if frames_timed else None,
        # A crowded machine makes some frames dear (caches, the disk's queue): the median frame too.
        "learner_cpu_ms_per_frame_median": round(1000 * statistics.median(per_frame), 3) if per_frame else None,
        "profile": str(args.cprofile) if args.cprofile else None,
    }, indent=1))
    return 0 if frames_timed == args.frames else 1


if __name__ == "__main__":
    sys.exit(main())
