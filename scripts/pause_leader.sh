#!/usr/bin/env bash
# SIGSTOP the leader for a while, then SIGCONT it: the others elect a new
# leader meanwhile, and the old one steps down when it wakes.
#   scripts/pause_leader.sh [RUN_DIR] [SECONDS]   (defaults runs/latest, 2)
set -euo pipefail
run=${1:-runs/latest}
seconds=${2:-2}

pid=$(rafting-cluster status --json --run-dir "$run" |
  python3 -c "import json,sys; l=[s for s in json.load(sys.stdin) if s.get('role')=='leader']; print(l[0]['pid'] if l else '')")
[ -n "$pid" ] || { echo "no leader right now" >&2; exit 1; }
echo "pausing the leader (pid $pid) for $seconds s"
kill -STOP "$pid"
sleep "$seconds"
kill -CONT "$pid"
sleep 1
rafting-cluster status --run-dir "$run"
