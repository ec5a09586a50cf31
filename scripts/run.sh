#!/usr/bin/env bash
# The main job on a fresh clone: set up the models, build t2g, start the HTTP service, load
# the demo district and show what it does, then keep serving until Ctrl-C.
#
#   1. scripts/setup-models.sh (idempotent: ~1 s when models/encoder/ is already in place)
#   2. cargo build --release --locked --bin t2g
#   3. t2g serve --addr 127.0.0.1:$T2G_PORT --data-dir $T2G_DATA_DIR   (in the background)
#   4. waits for GET /readyz, imports docs/examples/demo-summer.jsonl (44 places, summer)
#      with POST /imports and follows GET /imports/{id} until the job is done
#   5. asks one operator question in words (a winter description of one place) with
#      POST /queries, prints the top candidates and GET /explain/{match_id} of the first
#   6. t2g eval: every winter place (docs/examples/demo-winter.jsonl) against the summer
#      database, and prints Recall@K as served ("default" row): recognition across seasons
#   7. prints ready-to-paste curl examples and keeps the server in the foreground (Ctrl-C
#      stops it cleanly)
#
# Options:
#   --offline   no server: parse an example description, merge an example place and print
#               its graph statistics (t2g graph parse / merge / stats), then exit.
#   -h, --help  this text.
#
# Environment:
#   T2G_PORT=8080          port to listen on (127.0.0.1 only)
#   T2G_DATA_DIR=data/demo SQLite database, import spool, server log, eval results
#   T2G_PROFILE=release    "debug" builds and runs target/debug/t2g instead (much quicker to
#                          build, slower to run: for trying the script itself)
#   CARGO_TARGET_DIR       honoured, as by cargo
#   T2G_AUTH__ADMIN_KEY    if the service should require API keys: the script sends it
#   any other T2G_<SECTION>__<KEY> configures t2g as usual (see config/default.toml)
#
# Needs: a Rust toolchain, python3 with pip (set-up and JSON pretty-printing), curl, bash.
# Nothing is downloaded at run time except by scripts/setup-models.sh.
set -euo pipefail
cd "$(dirname "$0")/.."

offline=0
for arg in "$@"; do
    case "$arg" in
        --offline) offline=1 ;;
        -h | --help)
            sed -n '2,32p' "$0"
            exit 0
            ;;
        *)
            echo "run.sh: unknown option '$arg' (try --help)" >&2
            exit 2
            ;;
    esac
done

port=${T2G_PORT:-8080}
data_dir=${T2G_DATA_DIR:-data/demo}
profile=${T2G_PROFILE:-release}
base="http://127.0.0.1:$port"
summer=docs/examples/demo-summer.jsonl
winter=docs/examples/demo-winter.jsonl

# The operator's question: place main-09 (the fountain on the town green) as it looks in
# winter, boxed in, described in the operator's own words. No signage in it: the objects and
# their attributes have to carry the match.
query_text='A bronze heron statue on a wooden box covering the fountain, with a bare oak tree behind the fountain.'
query_expected=main-09

die() {
    echo "run.sh: error: $*" >&2
    exit 1
}
step() { printf '\n== %s\n' "$*"; }

for tool in cargo curl python3; do
    command -v "$tool" > /dev/null 2>&1 || die "'$tool' not found: install it and run again"
done
[[ "$port" =~ ^[0-9]+$ ]] && ((port > 0 && port < 65536)) || die "T2G_PORT must be a port number, got '$port'"

case "$profile" in
    release) build_flags=(--release) ;;
    debug) build_flags=() ;;
    *) die "T2G_PROFILE must be 'release' or 'debug', got '$profile'" ;;
esac
bin="${CARGO_TARGET_DIR:-target}/$profile/t2g"

# t2g maps every T2G_* environment variable onto a configuration key and refuses unknown
# ones, so this script's own variables must not reach it.
t2g() { env -u T2G_PORT -u T2G_DATA_DIR -u T2G_PROFILE "$bin" "$@"; }

# Refuse a port someone else is listening on, before the long build (t2g would fail to bind;
# should the port be taken during the build, the start-up check below reports t2g's error).
port_in_use() { (exec 3<> "/dev/tcp/127.0.0.1/$port") 2> /dev/null; }
if [ "$offline" = 0 ] && port_in_use; then
    die "port $port is already in use on 127.0.0.1: stop whatever listens there, or pick another port (T2G_PORT=8081 scripts/run.sh)"
fi

step "setting up the phrase encoder (scripts/setup-models.sh)"
scripts/setup-models.sh

step "building t2g ($profile): cargo build ${build_flags[*]+${build_flags[*]} }--locked --bin t2g"
cargo build "${build_flags[@]}" --locked --bin t2g
[ -x "$bin" ] || die "the build did not produce $bin"

if [ "$offline" = 1 ]; then
    step "t2g graph parse < docs/examples/description.txt"
    t2g graph parse < docs/examples/description.txt
    step "t2g graph merge < docs/examples/place.json"
    merged=$(t2g graph merge < docs/examples/place.json)
    echo "$merged"
    step "t2g graph stats (the merged place graph)"
    t2g graph stats <<< "$merged"
    exit 0
fi

# --- the service ---------------------------------------------------------------------------

mkdir -p "$data_dir"
log="$data_dir/t2g-serve.log"
tmp=$(mktemp -d "${TMPDIR:-/tmp}/t2g-run.XXXXXX")
server_pid=""
tail_pid=""

# Stops the server (SIGTERM: it finishes in-flight requests and parks a running import) and
# removes the temporary files, however the script ends.
cleanup() {
    trap - EXIT INT TERM
    if [ -n "$server_pid" ] && kill -0 "$server_pid" 2> /dev/null; then
        echo
        echo "run.sh: stopping the server (pid $server_pid)"
        kill -TERM "$server_pid" 2> /dev/null || true
        for _ in $(seq 1 150); do
            kill -0 "$server_pid" 2> /dev/null || break
            sleep 0.1
        done
        if kill -0 "$server_pid" 2> /dev/null; then
            echo "run.sh: the server did not stop within 15 s; killing it" >&2
            kill -KILL "$server_pid" 2> /dev/null || true
        fi
        wait "$server_pid" 2> /dev/null || true
        sleep 0.2 # let the log follower print the server's last lines
        echo "run.sh: stopped (data kept in $data_dir)"
    fi
    if [ -n "$tail_pid" ]; then kill "$tail_pid" 2> /dev/null || true; fi
    rm -rf "$tmp"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# API key header, if the service requires keys (the admin key also opens every read).
auth=()
key_var=T2G_AUTH__ADMIN_KEY
[ -n "${T2G_AUTH__ADMIN_KEY:-}" ] || key_var=T2G_AUTH__READ_KEY
key=${!key_var:-}
if [ -n "$key" ]; then auth=(-H "x-api-key: $key"); fi

# api METHOD PATH OUT [curl args...]: the response body goes to OUT; a non-2xx status stops
# the script with the service's problem+json message.
api() {
    local method=$1 path=$2 out=$3 code
    shift 3
    code=$(curl -sS -o "$out" -w '%{http_code}' -X "$method" ${auth[@]+"${auth[@]}"} "$@" "$base$path") ||
        die "$method $path: no answer from $base (is the server still running? see $log)"
    case "$code" in
        2??) ;;
        *) die "$method $path answered HTTP $code: $(cat "$out")" ;;
    esac
}

step "starting t2g serve on $base (data: $data_dir, log: $log)"
# Not through the t2g function: $! must be the server itself (env execs it), not a subshell.
env -u T2G_PORT -u T2G_DATA_DIR -u T2G_PROFILE "$bin" serve --addr "127.0.0.1:$port" \
    --data-dir "$data_dir" >> "$log" 2>&1 &
server_pid=$!

printf 'waiting for %s/readyz ' "$base"
ready=0
for _ in $(seq 1 600); do # 120 s: loading the models and rebuilding the index
    if ! kill -0 "$server_pid" 2> /dev/null; then
        echo
        tail -n 20 "$log" >&2
        server_pid=""
        die "the server exited during start-up (log above, full log in $log)"
    fi
    if [ "$(curl -s -o /dev/null -w '%{http_code}' "$base/readyz" || true)" = 200 ]; then
        ready=1
        break
    fi
    printf '.'
    sleep 0.2
done
echo
[ "$ready" = 1 ] || die "the server was not ready within 120 s (see $log)"
api GET /readyz "$tmp/ready.json"
echo "ready: $(cat "$tmp/ready.json")"

step "importing $summer (POST /imports, Content-Type: application/x-ndjson)"
api POST /imports "$tmp/job.json" -H 'Content-Type: application/x-ndjson' --data-binary "@$summer"
job=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["job_id"])' "$tmp/job.json")
echo "job $job accepted"
status=queued
while :; do
    api GET "/imports/$job" "$tmp/status.json"
    read -r status line < <(python3 - "$tmp/status.json" << 'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
total = s["total"] if s["total"] is not None else "?"
rate = f'{s["rate"]:.1f} places/s' if s.get("rate") else "-"
eta = f'eta {s["eta_s"]:.0f} s' if s.get("eta_s") else ""
print(s["status"], f'{s["status"]:<9} {s["done"]}/{total} done, {s["failed"]} failed, {rate} {eta}')
EOF
    )
    # One line rewritten in place on a terminal; a line per change in a log file.
    if [ -t 1 ]; then
        printf '\r  %-70s' "$line"
    elif [ "$line" != "${last_line:-}" ]; then
        echo "  $line"
    fi
    last_line=$line
    case "$status" in succeeded | failed | cancelled) break ;; esac
    sleep 0.5
done
if [ -t 1 ]; then echo; fi
if [ "$status" != succeeded ]; then
    python3 -m json.tool "$tmp/status.json" >&2
    die "the import ended '$status'"
fi
python3 - "$tmp/status.json" << 'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
for e in s["errors"]:
    print(f'  line {e["line"]}: {e["message"]}')
EOF

step "an operator's question in words (POST /queries)"
echo "\"$query_text\""
python3 -c 'import json, sys; print(json.dumps({"text": sys.argv[1], "k": 5}))' "$query_text" > "$tmp/query-in.json"
api POST /queries "$tmp/query.json" -H 'Content-Type: application/json' --data-binary "@$tmp/query-in.json"
python3 - "$tmp/query.json" "$query_expected" << 'EOF'
import json, sys
out, expected = json.load(open(sys.argv[1])), sys.argv[2]
g = out["query_graph"]
print(f'query graph: {len(g["nodes"])} objects, {len(g["edges"])} relations; '
      f'alpha {out["alpha"]["alpha"]:.2f} ({out["alpha"]["strategy"]}); mode {out["mode"]}; '
      f'{out["timings"]["total_ms"]:.0f} ms')
print(f'\n{"rank":>4}  {"place":<10} {"score":>6} {"semantic":>9} {"lexical":>8} {"structural":>10}  matched objects (query ~ place)')
for rank, c in enumerate(out["candidates"], 1):
    matched = "; ".join(f'{m["query_node"]} ~ {m["place_node"]} ({m["similarity"]:.2f})'
                        for m in c["matched_nodes"][:3]) or "-"
    print(f'{rank:>4}  {c["key"]:<10} {c["score"]:6.3f} {c["semantic"]:9.3f} {c["lexical"]:8.3f} '
          f'{c["structural"]:10.3f}  {matched}')
top = out["candidates"][0]["key"] if out["candidates"] else None
print(f'\nthe description was written for {expected}: '
      + ("found first." if top == expected else f"the first candidate is {top}."))
EOF
match_id=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["candidates"][0]["match_id"])' "$tmp/query.json")

step "why the first candidate? (GET /explain/$match_id)"
api GET "/explain/$match_id" "$tmp/explain.json"
python3 - "$tmp/explain.json" << 'EOF'
import json, sys, textwrap
e = json.load(open(sys.argv[1]))
print(textwrap.fill(e["explanation"]["summary"], width=96))
EOF

step "recognition across seasons: t2g eval, winter queries against the summer database"
echo "t2g eval --database $summer --queries $winter --radius-m 10"
eval_json="$data_dir/eval-summer-winter.json"
t2g eval --database "$summer" --queries "$winter" --radius-m 10 --json "$eval_json" > "$tmp/eval.txt" 2>&1 ||
    {
        cat "$tmp/eval.txt" >&2
        die "t2g eval failed"
    }
python3 - "$eval_json" << 'EOF'
import json, sys
out = json.load(open(sys.argv[1]))
ks = out["ks"]
print(f'{out["queries"]} winter queries, positives: the summer place within {out["radius_m"]:g} m')
print(f'{"method":<28}' + "".join(f'{"R@" + str(k):>8}' for k in ks))
rows = {r["name"]: r for r in out["rows"]}
labels = {"default": "default (as served)", "tfidf-raw-bigram": "TF-IDF raw text (1-2 grams)",
          "sp-kernel": "shortest-path kernel only"}
for name, label in labels.items():
    if name in rows:
        print(f'{label:<28}' + "".join(f'{rows[name]["recall"][str(k)]:8.1f}' for k in ks))
print(f'(all rows: {sys.argv[1]})')
EOF

step "try it yourself"
key_hint=""
# Double quotes: pasted into a shell, the variable expands there (the key is never printed).
if [ -n "$key" ]; then key_hint=" -H \"x-api-key: \$$key_var\""; fi
cat << EOF
# an operator's description (text query)
curl -s$key_hint -H 'Content-Type: application/json' $base/queries \\
  -d '{"text": "a bookshop with a mural of a hot air balloon on the side wall, sign says PAGE & QUILL", "k": 5}'

# a fleet vehicle's frames (descriptions here; image / image_url frames need a [vlm] model server)
curl -s$key_hint -H 'Content-Type: application/json' $base/queries \\
  -d '{"frames": [{"description": "From left to right, the features are: 1. A red brick fire station with three garage doors; 2. A square brick tower; 3. A flagpole."},
                  {"description": "An antique bell on a granite base in front of the fire station."}], "k": 3}'

# explain a candidate: take a match_id from a query answer
curl -s$key_hint $base/explain/MATCH_ID                 # JSON
curl -s$key_hint "$base/explain/MATCH_ID?format=dot" | dot -Tsvg > match.svg   # Graphviz

# import a traversal (JSONL, one place per line) and follow the job
curl -s$key_hint -H 'Content-Type: application/x-ndjson' --data-binary @$winter $base/imports
curl -s$key_hint $base/imports/JOB_ID

# places, health, metrics, API docs
curl -s$key_hint "$base/places?traversal=demo-summer&limit=5"
curl -s $base/healthz; curl -s $base/readyz; curl -s $base/metrics | head
#   Swagger UI: $base/docs   OpenAPI: $base/openapi.json
EOF

step "serving on $base (log: $log). Press Ctrl-C to stop."
tail -n 0 -f "$log" &
tail_pid=$!
wait "$server_pid" || true
server_pid=""
die "the server stopped on its own (see $log)"
