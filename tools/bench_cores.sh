#!/bin/bash
# `patrol plan --out` before and after a change, side by side, on both cores and on one
# (taskset -c 0): wall time, peak memory, the stages line, and whether the plan JSON is the
# before's, byte for byte (the version and the mission id aside).
#
#   tools/bench_cores.sh SITE.yaml BEFORE_COMMIT [ROUNDS]
#
# Makes a git worktree of BEFORE_COMMIT in a temporary folder (removed at the end) and runs
# both trees with this checkout's .venv, alternating, ROUNDS times (default 2). The first
# round of a tree compiles its numba kernels: read the later rounds.
set -euo pipefail
site=$(realpath "$1")
before=$2
rounds=${3:-2}
here=$(cd "$(dirname "$0")/.." && pwd)
py=$here/.venv/bin/python
work=$(mktemp -d)
trap 'git -C "$here" worktree remove --force "$work/before" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
git -C "$here" worktree add -q "$work/before" "$before"
same() {  # plan JSONs equal but for the version and the mission id
  "$py" - "$1" "$2" <<'EOF'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
for d in (a, b):
    d.pop("version", None), d.pop("mission_id", None)
print("same plan.json" if json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True) else "PLAN.JSON DIFFERS")
EOF
}
for round in $(seq 1 "$rounds"); do
  for cpus in "$(taskset -pc $$ | sed 's/.*: //')" 0; do
    for tree in "$work/before" "$here"; do
      name=$([ "$tree" = "$here" ] && echo after || echo before)
      out=$work/out-$name
      rm -rf "$out"
      (cd "$tree" && /usr/bin/time -f "%e s wall, %M KB peak" taskset -c "$cpus" "$py" -m mission.cli plan "$site" --out "$out" > "$work/log" 2>&1)
      echo "round $round, cpus $cpus, $name: $(tail -1 "$work/log")"
      echo "  $(grep -o 'stages:.*' "$work/log")"
      [ "$name" = before ] && cp "$out/plan.json" "$work/before.json"
      [ "$name" = after ] && echo "  $(same "$work/before.json" "$out/plan.json")"
    done
  done
done
