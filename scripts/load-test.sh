#!/usr/bin/env bash
# Load check of the HTTP service with oha (`cargo install oha --locked`): a release
# `t2g serve` holding the Street360Loc train places (5001) answers operator text queries (the
# first descriptions of the 500 validation queries, one JSON body per line, sent in turn with
# `oha -Z`) over 16 connections, in two measured phases after a warm-up:
#
#   1. saturation:  oha -c 16 -z 60s           (the most queries per second, p50/p99)
#   2. fixed rate:  oha -c 16 -z 60s -q 200    (p50/p99 at 200 queries/s, latency corrected
#                                              for coordinated omission)
#
#   scripts/load-test.sh                       # build, start, import, load, report
#   T2G_LOAD_SECONDS=30 T2G_LOAD_RATE=300 scripts/load-test.sh
#   T2G_LOAD_BIN=/tmp/t2g scripts/load-test.sh # this binary instead of building one
#   T2G_LOAD_DATA=DIR scripts/load-test.sh     # start from a copy of DIR (a --data-dir that
#                                              # already holds the places: no import)
#   T2G_LOAD_CONFIG=FILE scripts/load-test.sh  # serve with --config FILE
#   T2G_LOAD_PROBE_SECONDS=0 scripts/load-test.sh  # skip the 10 s probe of machine stalls
#
# Prints one line per phase (requests/s, p50/p90/p99 in ms, non-2xx and failed requests) and
# fails if any request was not answered 2xx (the server's log is then shown; oha ends the
# requests still in flight at the deadline, which are counted apart and are no failure). oha's full JSON reports are kept in
# $T2G_LOAD_OUT (default: a temporary directory, removed at exit).
set -euo pipefail
cd "$(dirname "$0")/.."
data=../shared/data/street360loc
port=${T2G_LOAD_PORT:-18080}
seconds=${T2G_LOAD_SECONDS:-60}
connections=${T2G_LOAD_CONNECTIONS:-16}
rate=${T2G_LOAD_RATE:-200}
command -v oha >/dev/null || { echo "load-test: oha is missing (cargo install oha --locked)" >&2; exit 1; }
[ -f "$data/val-queries.jsonl" ] || { echo "load-test: $data/val-queries.jsonl not found" >&2; exit 1; }

scripts/setup-models.sh
if [ -n "${T2G_LOAD_BIN:-}" ]; then
  bin=$T2G_LOAD_BIN
else
  cargo build --release --locked --bin t2g
  bin=target/release/t2g
fi
dir=$(mktemp -d)
out=${T2G_LOAD_OUT:-$dir/reports}
mkdir -p "$out"
bodies="$dir/bodies.jsonl"
python3 - "$data/val-queries.jsonl" > "$bodies" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    place = json.loads(line)
    print(json.dumps({"text": place["frames"][0]["description"], "k": 10}))
PY

if [ -n "${T2G_LOAD_DATA:-}" ]; then
  cp -r "$T2G_LOAD_DATA" "$dir/data"
fi
T2G_LOG=warn "$bin" serve ${T2G_LOAD_CONFIG:+--config "$T2G_LOAD_CONFIG"} --addr "127.0.0.1:$port" --data-dir "$dir/data" 2>"$dir/serve.log" &
server=$!
trap 'kill $server 2>/dev/null; wait $server 2>/dev/null; rm -rf "$dir"' EXIT
base="http://127.0.0.1:$port"
until curl -sf "$base/readyz" >/dev/null; do
  kill -0 $server 2>/dev/null || { echo "load-test: the server exited:" >&2; tail -20 "$dir/serve.log" >&2; exit 1; }
  sleep 0.2
done

if [ -z "${T2G_LOAD_DATA:-}" ]; then
  [ -f "$data/train-all.jsonl" ] || { echo "load-test: $data/train-all.jsonl not found" >&2; exit 1; }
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
fi
curl -s "$base/metrics" | grep -E '^t2g_index_places ' || true

load() { # name, extra oha flags...
  local name=$1
  shift
  oha --no-tui --output-format json -o "$out/$name.json" -c "$connections" \
    -m POST -T application/json -Z "$bodies" "$@" "$base/queries"
}

# Warm-up (phrase caches, page cache, allocator), then the measured phases.
load warmup -z 5s
echo "load average before the measured phases: $(cut -d' ' -f1-3 /proc/loadavg)"
# How often this machine itself stalls (a virtual machine whose host deschedules it): one
# busy loop watching its clock while the server is idle. A stall delays every request in
# flight, so at 16 connections its length adds straight to the tail percentiles.
probe=${T2G_LOAD_PROBE_SECONDS:-10}
if [ "$probe" != 0 ]; then
  python3 - "$probe" <<'PY'
import sys, time
seconds = float(sys.argv[1])
start = last = time.perf_counter()
gaps = []
while last - start < seconds:
    now = time.perf_counter()
    if now - last > 0.005:
        gaps.append((now - last) * 1e3)
    last = now
gaps.sort()
worst = ", ".join(f"{g:.0f}" for g in gaps[-5:])
print(f"machine stalls while idle: {len(gaps)} over 5 ms in {seconds:.0f} s, "
      f"{sum(g > 20 for g in gaps)} over 20 ms (longest, ms: {worst or '-'})")
PY
fi
load saturation -z "${seconds}s"
load rate -z "${seconds}s" -q "$rate" --latency-correction

python3 - "$out" <<'PY' || { echo "load-test: the server's log:" >&2; tail -20 "$dir/serve.log" >&2; exit 1; }
import json, os, sys
failed = False
for name in ["saturation", "rate"]:
    r = json.load(open(os.path.join(sys.argv[1], name + ".json")))
    s, p = r["summary"], r["latencyPercentiles"]
    codes = r.get("statusCodeDistribution", {})
    ok = sum(n for c, n in codes.items() if c.startswith("2"))
    bad = sum(n for c, n in codes.items() if not c.startswith("2"))
    errors = r.get("errorDistribution", {})
    # oha aborts the requests in flight at the deadline: not failures of the server.
    aborted = sum(n for e, n in errors.items() if "deadline" in e)
    other = sum(errors.values()) - aborted
    ms = lambda v: f"{v * 1e3:.1f}" if v is not None else "-"
    print(f"{name:>10}: {s['requestsPerSec']:.1f} requests/s, {ok} 2xx, {bad} non-2xx, "
          f"{other} failed ({aborted} cut at the deadline); latency ms p50 {ms(p['p50'])} "
          f"p90 {ms(p['p90'])} p99 {ms(p['p99'])} max {ms(s['slowest'])}")
    if bad or other:
        print(f"load-test: {name}: errors {errors} status codes {codes}", file=sys.stderr)
        failed = True
sys.exit(1 if failed else 0)
PY
curl -s "$base/metrics" | grep -E '^t2g_(index_places|phrase_cache_hit_ratio) ' || true
