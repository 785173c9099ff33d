#!/usr/bin/env bash
# Kill -9 the leader of a running cluster and watch another take over.
#   scripts/kill_leader.sh [RUN_DIR]          (default runs/latest)
set -euo pipefail
run=${1:-runs/latest}

leader_field() {  # print FIELD of the current leader, or nothing
  rafting-cluster status --json --run-dir "$run" |
    python3 -c "import json,sys; l=[s for s in json.load(sys.stdin) if s.get('role')=='leader']; print(max(l,key=lambda s:s['term'])[sys.argv[1]] if l else '')" "$1"
}

old=$(leader_field id)
pid=$(leader_field pid)
[ -n "$old" ] || { echo "no leader right now" >&2; exit 1; }
echo "killing leader $old (pid $pid)"
start=$(date +%s%N)
kill -9 "$pid"
for _ in $(seq 100); do
  new=$(leader_field id)
  if [ -n "$new" ] && [ "$new" != "$old" ]; then
    echo "new leader $new after $(( ($(date +%s%N) - start) / 1000000 )) ms (as seen from this shell, status polls included)"
    exit 0
  fi
  sleep 0.05
done
echo "no new leader within 5 s" >&2
exit 1
