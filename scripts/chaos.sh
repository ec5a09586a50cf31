#!/usr/bin/env bash
# The chaos check (tests/chaos.rs) at full length: rounds of mixed load on a real
# `t2g serve` (queries, upserts, deletes, an import, image frames through a fake VLM that is
# down, slow past its timeout, answering garbage or 429 in turn), each ended by SIGKILL at a
# random moment and a restart, then checked: integrity, acknowledged writes, duplicates,
# resumed imports, and the restarted index against a fresh rebuild.
#
#   scripts/chaos.sh              # 20 rounds, seed 1
#   T2G_CHAOS_ROUNDS=50 T2G_CHAOS_SEED=7 scripts/chaos.sh
#
# With `--store postgres`, the replica check instead (tests/postgres_takeover.rs): two
# replicas on a real PostgreSQL, one SIGKILLed in the middle of an import each round, the
# other taking the job over; exact place counts, then the database killed and restarted
# under load. 10 rounds by default; fails unless every takeover came within lease + 5 s.
#
#   scripts/chaos.sh --store postgres
#   T2G_CHAOS_ROUNDS=30 scripts/chaos.sh --store postgres
#
# CI runs the same tests with 3 rounds each (scripts/test.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
store=sqlite
if [[ "${1:-}" == "--store" ]]; then
    store="${2:?--store needs sqlite or postgres}"
fi
if [[ ! -f models/encoder/manifest.json ]]; then
    echo "models missing: run scripts/setup-models.sh first" >&2
    exit 1
fi
if [[ "$store" == "postgres" ]]; then
    export T2G_TAKEOVER_ROUNDS="${T2G_CHAOS_ROUNDS:-10}"
    log=$(mktemp)
    trap 'rm -f "$log"' EXIT
    cargo test --test postgres_takeover -- --nocapture 2>&1 | tee "$log" |
        grep -E "^(round|takeover|test )|panicked|FAILED|error"
    summary=$(grep -E "^takeover: " "$log" || true)
    grep -qE "^test result: ok" "$log" || { echo "chaos: the replica check failed" >&2; exit 1; }
    worst=$(sed -nE 's/.*worst ([0-9]+) ms, lease ([0-9]+) ms.*/\1/p' <<<"$summary")
    lease=$(sed -nE 's/.*worst ([0-9]+) ms, lease ([0-9]+) ms.*/\2/p' <<<"$summary")
    if [[ -z "$worst" || "$worst" -gt $((lease + 5000)) ]]; then
        echo "chaos: a takeover took ${worst:-?} ms, more than lease + 5 s = $((lease + 5000)) ms" >&2
        exit 1
    fi
    echo "chaos: $T2G_TAKEOVER_ROUNDS kill rounds, 0 lost, 0 duplicated; worst takeover $worst ms (target <= $((lease + 5000)) ms)"
    exit 0
elif [[ "$store" != "sqlite" ]]; then
    echo "--store: sqlite or postgres, not $store" >&2
    exit 2
fi
export T2G_CHAOS_ROUNDS="${T2G_CHAOS_ROUNDS:-20}"
export T2G_CHAOS_SEED="${T2G_CHAOS_SEED:-1}"
cargo test --test chaos -- --nocapture --test-threads 1 2>&1 | grep -E "^(round|chaos:|test |thread|  )|panicked|FAILED|error" 
