#!/usr/bin/env bash
# Load check of the HTTP service: a release `t2g serve` holding the Street360Loc train places
# (5001, imported over HTTP) answers queries it has never seen, the workload a fleet sends.
# Every body is sent exactly once (scripts/load_client.py; oha's `-Z` draws bodies at random
# with replacement, so it replays some: warm caches), and every phase starts a fresh server on
# a fresh copy of the data dir that holds only the imported places: the phrase vectors stored
# by the import are the cache state (the honest case), replayed bodies are not. The client
# runs on the same cores as the server.
#
#   import        5001 train places into an empty data dir, POST /imports: places/s (the
#                 first run's data dir is the template of the other phases)
#   novel-frames  the 500 validation queries as 4-frame queries, one at a time (-c 1):
#                 latency without queueing
#   novel-texts   their 2000 frame descriptions as single texts, 16 connections: queries/s
#   warm-texts    the same 2000 texts again on the same server (warm caches; labelled, not the
#                 headline)
#   during-import the 2000 texts at 16 connections while the 5001 train places import again
#                 as a second traversal (the index grows from 5001 to 10002 places; their
#                 phrases are stored, as for a fleet re-driving a mapped city): p99 against
#                 novel-texts', whether any query was refused, how far the import got
#   second-import the 5001 train places as a second traversal into a fresh copy of the data
#                 dir, with no queries (phrases known, as in during-import): places/s
#   burst         600 of the texts at once, 192 connections (T2G_LOAD_BURST_CONNECTIONS), on
#                 a fresh server with the shipped admission control: every answer must be
#                 200, or 503 with Retry-After (shed); p99 of the 200s
#
#   scripts/load-test.sh                       # build, import, every phase, report
#   T2G_LOAD_RUNS=3 scripts/load-test.sh       # each query phase 3 times, medians reported
#   T2G_LOAD_BIN=/tmp/t2g scripts/load-test.sh # this binary instead of building one
#   T2G_LOAD_DATA=DIR scripts/load-test.sh     # start from copies of DIR (a --data-dir that
#                                              # already holds the places: no import phase)
#   T2G_LOAD_CONFIG=FILE scripts/load-test.sh  # serve with --config FILE
#   T2G_LOAD_PHASES="novel-frames novel-texts" scripts/load-test.sh   # only these
#   T2G_LOAD_KEEP=DIR scripts/load-test.sh     # also keep the imported data dir in DIR
#
# Prints one line per phase and run (requests/s, p50/p90/p99 in ms, status codes, the
# service's own median stage timings) and a summary of medians; fails if a query was answered
# other than 2xx (a 422 for a text naming no static object is allowed: it is the service's
# answer, counted apart). The JSON reports are kept in $T2G_LOAD_OUT (default: a temporary
# directory, removed at exit).
set -euo pipefail
cd "$(dirname "$0")/.."
data=../shared/data/street360loc
port=${T2G_LOAD_PORT:-18080}
connections=${T2G_LOAD_CONNECTIONS:-16}
runs=${T2G_LOAD_RUNS:-1}
phases=${T2G_LOAD_PHASES:-import novel-frames novel-texts warm-texts during-import burst}
burst_connections=${T2G_LOAD_BURST_CONNECTIONS:-192}
for f in val-queries.jsonl train-all.jsonl; do
  [ -f "$data/$f" ] || { echo "load-test: $data/$f not found" >&2; exit 1; }
done

scripts/setup-models.sh >/dev/null
if [ -n "${T2G_LOAD_BIN:-}" ]; then
  bin=$T2G_LOAD_BIN
else
  cargo build --release --locked --bin t2g
  bin=target/release/t2g
fi
dir=$(mktemp -d)
out=${T2G_LOAD_OUT:-$dir/reports}
mkdir -p "$out"
server=
stop() {
  if [ -n "$server" ]; then
    kill "$server" 2>/dev/null || true
    wait "$server" 2>/dev/null || true
    server=
  fi
}
trap 'stop; rm -rf "$dir"' EXIT
base="http://127.0.0.1:$port"

python3 - "$data/val-queries.jsonl" "$dir" <<'PY'
import json, sys
src, out = sys.argv[1], sys.argv[2]
with open(f"{out}/frames.jsonl", "w") as frames, open(f"{out}/texts.jsonl", "w") as texts:
    for line in open(src):
        place = json.loads(line)
        descs = [f["description"] for f in place["frames"]]
        frames.write(json.dumps({"frames": [{"description": d} for d in descs], "k": 10}) + "\n")
        for d in descs:
            texts.write(json.dumps({"text": d, "k": 10}) + "\n")
PY
python3 - "$data/train-all.jsonl" "$dir/second-traversal.jsonl" <<'PY'
import json, sys
with open(sys.argv[2], "w") as out:
    for line in open(sys.argv[1]):
        place = json.loads(line)
        place["traversal"] = "load-test-second-pass"
        out.write(json.dumps(place) + "\n")
PY

start() { # data dir
  T2G_LOG=warn "$bin" serve ${T2G_LOAD_CONFIG:+--config "$T2G_LOAD_CONFIG"} --addr "127.0.0.1:$port" --data-dir "$1" 2>>"$dir/serve.log" &
  server=$!
  until curl -sf "$base/readyz" >/dev/null; do
    kill -0 "$server" 2>/dev/null || { echo "load-test: the server exited:" >&2; tail -20 "$dir/serve.log" >&2; exit 1; }
    sleep 0.2
  done
}

import() { # jsonl file; prints "<places> <seconds>"; waits for the job
  local started job status
  started=$(date +%s.%N)
  job=$(curl -sf "$base/imports" -H 'content-type: application/x-ndjson' --data-binary "@$1" |
    python3 -c 'import json,sys; print(json.load(sys.stdin)["job_id"])')
  while :; do
    status=$(curl -sf "$base/imports/$job")
    set -- $(python3 -c 'import json,sys; j=json.loads(sys.argv[1]); print(j["status"], j["done"], j["failed"])' "$status")
    [ "$1" = succeeded ] && break
    if [ "$1" = failed ] || [ "$1" = cancelled ]; then echo "load-test: import $1" >&2; exit 1; fi
    sleep 0.5
  done
  python3 -c "import time; print($2, f'{time.time() - $started:.2f}')"
}

load() { # report name, bodies, connections
  python3 scripts/load_client.py "$base/queries" "$2" "$3" "$out/$1.json"
}

template=$dir/template
if [ -n "${T2G_LOAD_DATA:-}" ]; then
  cp -r "$T2G_LOAD_DATA" "$template"
else
  start "$template"
  set -- $(import "$data/train-all.jsonl")
  stop
  echo "$1 $2" > "$out/import.txt"
  if [ -n "${T2G_LOAD_KEEP:-}" ]; then rm -rf "$T2G_LOAD_KEEP"; cp -r "$template" "$T2G_LOAD_KEEP"; fi
fi

echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(nproc) cores; load average $(cut -d' ' -f1-3 /proc/loadavg)"
for run in $(seq 1 "$runs"); do
  for phase in $phases; do
    rm -rf "$dir/data"
    case $phase in
      import)
        # The template's own import is the first run's; later runs import afresh.
        if [ "$run" -gt 1 ] || [ -n "${T2G_LOAD_DATA:-}" ]; then
          mkdir -p "$dir/data"; start "$dir/data"
          set -- $(import "$data/train-all.jsonl"); stop
        else
          set -- $(cat "$out/import.txt")
        fi
        echo "$1 $2" > "$out/import-$run.txt" ;;
      second-import)
        cp -r "$template" "$dir/data"; start "$dir/data"
        set -- $(import "$dir/second-traversal.jsonl")
        echo "$1 $2" > "$out/second-import-$run.txt" ;;
      novel-frames)
        cp -r "$template" "$dir/data"; start "$dir/data"
        load "$phase-$run" "$dir/frames.jsonl" 1 ;;
      novel-texts)
        cp -r "$template" "$dir/data"; start "$dir/data"
        load "$phase-$run" "$dir/texts.jsonl" "$connections" ;;
      warm-texts)
        cp -r "$template" "$dir/data"; start "$dir/data"
        load "warmup-$run" "$dir/texts.jsonl" "$connections" >/dev/null
        load "$phase-$run" "$dir/texts.jsonl" "$connections" ;;
      during-import)
        cp -r "$template" "$dir/data"; start "$dir/data"
        import "$dir/second-traversal.jsonl" > "$out/$phase-$run.import" &
        importer=$!
        sleep 1 # the import is under way
        load "$phase-$run" "$dir/texts.jsonl" "$connections"
        curl -sf "$base/metrics" | grep -E '^t2g_index_places ' > "$out/$phase-$run.places" || true
        wait "$importer"
        # How long the import's index refreshes took, and how long each held the write lock.
        curl -sf "$base/metrics" \
          | grep -E '^t2g_index_refresh(_hold)?_seconds_(sum|count) |^t2g_index_refreshes_total\{' \
          | sed -E 's/^t2g_index_refreshes_total\{kind="([a-z]+)"\}/refreshes_\1/' \
          > "$out/$phase-$run.refresh" || true ;;
      burst)
        cp -r "$template" "$dir/data"; start "$dir/data"
        head -n 600 "$dir/texts.jsonl" > "$dir/burst.jsonl"
        load "$phase-$run" "$dir/burst.jsonl" "$burst_connections" ;;
      *) echo "load-test: unknown phase $phase" >&2; exit 2 ;;
    esac
    stop
  done
done

python3 - "$out" "$runs" "$phases" <<'PY' || { echo "load-test: the server's log:" >&2; tail -20 "$dir/serve.log" >&2; exit 1; }
import json, os, statistics, sys
out, runs, phases = sys.argv[1], int(sys.argv[2]), sys.argv[3].split()
failed = False
medians = {}
for phase in phases:
    rows = []
    if phase in ("import", "second-import"):
        for run in range(1, runs + 1):
            places, secs = open(os.path.join(out, f"{phase}-{run}.txt")).read().split()
            rate = int(places) / float(secs)
            print(f"{phase:>13} run {run}: {places} places in {secs} s: {rate:.1f} places/s")
            rows.append(rate)
        medians[phase] = statistics.median(rows)
        continue
    for run in range(1, runs + 1):
        r = json.load(open(os.path.join(out, f"{phase}-{run}.json")))
        p = r["latency_ms"]
        codes = r["status_codes"]
        ok = sum(n for c, n in codes.items() if c.startswith("2"))
        no_object = codes.get("422", 0)
        # In the burst, a 503 with Retry-After is the service shedding load, as it should.
        shed = codes.get("503", 0) - r.get("unavailable_without_retry_after", 0) if phase == "burst" else 0
        bad = sum(n for c, n in codes.items() if not c.startswith("2") and c != "422") - shed
        errors = r["error_count"]
        st = r["service_stage_median_ms"]
        stages = " ".join(f"{k[:-3]} {st[k]:.1f}" for k in ("parse_ms", "encode_ms", "search_ms", "explain_ms", "total_ms") if k in st)
        extra = ""
        if phase == "burst":
            okp = r["ok_latency_ms"]
            extra = f"; shed 503 + Retry-After: {shed}; the 200s: p50 {okp['p50']:.1f} p99 {okp['p99']:.1f} max {okp['max']:.1f} ms"
        if phase == "during-import":
            places, secs = open(os.path.join(out, f"{phase}-{run}.import")).read().split()
            at_end = open(os.path.join(out, f"{phase}-{run}.places")).read().split()[-1:] or ["?"]
            extra = f"; import beside it: {places} places in {secs} s ({int(places) / float(secs):.1f}/s), {at_end[0]} indexed when the queries ended"
            m = {}
            path = os.path.join(out, f"{phase}-{run}.refresh")
            if os.path.exists(path):
                m = dict((k, float(v)) for k, v in (l.split() for l in open(path) if l.strip()))
            for name, what in (("t2g_index_refresh_seconds", "refreshes"), ("t2g_index_refresh_hold_seconds", "their write hold")):
                n = m.get(f"{name}_count", 0)
                if n:
                    extra += f"; {what}: {int(n)}, mean {m[f'{name}_sum'] / n * 1e3:.1f} ms"
            kinds = [f"{int(m[f'refreshes_{k}'])} {k}" for k in ("incremental", "full") if f"refreshes_{k}" in m]
            if kinds:
                extra += f" ({', '.join(kinds)})"
        print(f"{phase:>13} run {run}: {r['requests_per_s']:.1f} q/s, {ok} 2xx, {no_object} 422, "
              f"{bad} other, {errors} failed; ms p50 {p['p50']:.1f} p90 {p['p90']:.1f} "
              f"p99 {p['p99']:.1f} max {p['max']:.1f}; service medians (ms): {stages}{extra}")
        if bad or errors:
            print(f"load-test: {phase}: status codes {codes}, errors {r['errors']}", file=sys.stderr)
            failed = True
        rows.append((r["requests_per_s"], p["p50"], p["p99"]))
    medians[phase] = [statistics.median(c) for c in zip(*rows)]
print(f"medians over {runs} run(s):")
for phase, m in medians.items():
    if phase in ("import", "second-import"):
        print(f"  {phase:>13}: {m:.1f} places/s")
        continue
    qps, p50, p99 = m
    label = " (replayed bodies, warm caches)" if phase.startswith("warm") else ""
    print(f"  {phase:>13}: {qps:.1f} q/s, p50 {p50:.1f} ms, p99 {p99:.1f} ms{label}")
if "during-import" in medians and "novel-texts" in medians:
    print(f"  during-import p99 / novel-texts p99: {medians['during-import'][2] / medians['novel-texts'][2]:.2f}")
sys.exit(1 if failed else 0)
PY
