#!/usr/bin/env bash
# Load check of the HTTP service: a release `t2g serve` holding the Street360Loc train places
# (5001), answering operator text queries (the validation queries' first descriptions) at
# concurrency 16 for 60 s with wrk (Debian package `wrk`).
#
#   scripts/load-test.sh                  # build, start, import, load, report
#   T2G_LOAD_SECONDS=30 T2G_LOAD_CONNECTIONS=16 scripts/load-test.sh
#
# Prints wrk's latency distribution (p50/p75/p90/p99), requests/s and non-2xx counts.
set -euo pipefail
cd "$(dirname "$0")/.."
data=../shared/data/street360loc
port=${T2G_LOAD_PORT:-18080}
seconds=${T2G_LOAD_SECONDS:-60}
connections=${T2G_LOAD_CONNECTIONS:-16}
command -v wrk >/dev/null || { echo "load-test: wrk is missing (apt-get install wrk)" >&2; exit 1; }
[ -f "$data/train-all.jsonl" ] || { echo "load-test: $data/train-all.jsonl not found" >&2; exit 1; }

scripts/setup-models.sh
cargo build --release --locked --bin t2g
dir=$(mktemp -d)
bodies="$dir/bodies.jsonl"
python3 - "$data/val-queries.jsonl" > "$bodies" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    place = json.loads(line)
    print(json.dumps({"text": place["frames"][0]["description"], "k": 10}))
PY

T2G_LOG=warn target/release/t2g serve --addr "127.0.0.1:$port" --data-dir "$dir/data" &
server=$!
trap 'kill $server 2>/dev/null; wait $server 2>/dev/null; rm -rf "$dir"' EXIT
base="http://127.0.0.1:$port"
until curl -sf "$base/readyz" >/dev/null; do
  kill -0 $server 2>/dev/null || { echo "load-test: the server exited" >&2; exit 1; }
  sleep 0.2
done

started=$(date +%s.%N)
job=$(curl -sf "$base/imports" -H 'content-type: application/x-ndjson' \
  --data-binary "@$data/train-all.jsonl" | python3 -c 'import json,sys; print(json.load(sys.stdin)["job_id"])')
while :; do
  status=$(curl -sf "$base/imports/$job")
  state=$(python3 -c 'import json,sys; j=json.loads(sys.argv[1]); print(j["status"], j["done"], j["failed"], j["total"])' "$status")
  set -- $state
  [ "$1" = succeeded ] && break
  [ "$1" = failed ] || [ "$1" = cancelled ] && { echo "load-test: import $1" >&2; exit 1; }
  sleep 1
done
elapsed=$(python3 -c "import time; print(f'{time.time() - $started:.1f}')")
echo "imported $2 places ($3 failed lines) in ${elapsed} s: $(python3 -c "print(f'{$2 / $elapsed:.1f}')") places/s"

# Warm-up (phrase caches, page cache), then the measured run.
T2G_LOAD_BODIES="$bodies" wrk -t2 -c"$connections" -d5s -s scripts/load-test.lua "$base" >/dev/null
T2G_LOAD_BODIES="$bodies" wrk -t2 -c"$connections" -d"${seconds}s" --latency \
  -s scripts/load-test.lua "$base"
curl -s "$base/metrics" | grep -E '^t2g_(index_places|phrase_cache_hit_ratio) ' || true
