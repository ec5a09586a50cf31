#!/usr/bin/env bash
# Start-up of a release server from a data dir, as the scale figures in docs/benchmarks.md
# measure it: the dir is copied (the original is never touched), `t2g serve` starts on it,
# and once /readyz answers the script prints the seconds to ready, the server's resident set
# (VmRSS) and the index's own count per place (/metrics). The server is stopped on exit.
#
#   scripts/startup.sh BIN DATA_DIR [PORT]      # e.g. target/release/t2g /work/data 18190
#
# Run it on an empty data dir too: the RSS growth per place is
# (RSS − empty RSS) / places.
set -euo pipefail

if [ $# -lt 2 ]; then
    sed -n '2,/^set -euo/p' "$0" | sed '$d' >&2
    exit 2
fi
bin=$1
data=$2
port=${3:-18190}
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
pid=
cleanup() {
    if [ -n "$pid" ]; then
        kill "$pid" 2>/dev/null || true
        wait "$pid" 2>/dev/null || true
    fi
    rm -rf "$tmp"
}
trap cleanup EXIT
cp -r "$data" "$tmp/data"
start=$(date +%s%N)
T2G_LOG=warn "$bin" serve --addr "127.0.0.1:$port" --data-dir "$tmp/data" 2>"$tmp/serve.log" &
pid=$!
until curl -sf "http://127.0.0.1:$port/readyz" >/dev/null; do
    if ! kill -0 "$pid" 2>/dev/null; then
        echo "startup.sh: the server exited:" >&2
        tail -20 "$tmp/serve.log" >&2
        exit 1
    fi
    sleep 0.05
done
ready=$(date +%s%N)
metrics=$(curl -sf "http://127.0.0.1:$port/metrics")
rss_kb=$(awk '/^VmRSS/ {print $2}' "/proc/$pid/status")
per_place=$(awk '/^t2g_index_bytes_per_place/ {print $2}' <<<"$metrics")
places=$(awk '/^t2g_index_places / {print $2}' <<<"$metrics")
awk -v s="$start" -v r="$ready" -v rss="$rss_kb" -v b="$per_place" -v n="$places" 'BEGIN {
    printf "ready %.2f s, RSS %.1f MB, index %s B per place, %s places\n", (r - s) / 1e9, rss / 1024, b, n
}'
