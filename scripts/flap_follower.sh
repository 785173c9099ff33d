#!/usr/bin/env bash
# Kill and restart a follower in a loop: it must catch up every time.
#   scripts/flap_follower.sh [RUN_DIR] [TIMES]   (defaults runs/latest, 5)
set -euo pipefail
run=${1:-runs/latest}
times=${2:-5}

follower() {
  rafting-cluster status --json --run-dir "$run" |
    python3 -c "import json,sys; f=[s for s in json.load(sys.stdin) if s.get('role')=='follower']; print(f[0]['id'] if f else '')"
}

for i in $(seq "$times"); do
  node=$(follower)
  [ -n "$node" ] || { echo "no follower to flap" >&2; exit 1; }
  kill -9 "$(cat "$run/nodes/$node/pid")"
  echo "round $i: killed follower $node"
  sleep 1
  rafting-cluster restart "$node" --run-dir "$run"
  sleep 2
done
rafting-cluster status --run-dir "$run"
