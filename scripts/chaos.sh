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
# CI runs the same test with 3 rounds (scripts/test.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
export T2G_CHAOS_ROUNDS="${T2G_CHAOS_ROUNDS:-20}"
export T2G_CHAOS_SEED="${T2G_CHAOS_SEED:-1}"
if [[ ! -f models/encoder/manifest.json ]]; then
    echo "models missing: run scripts/setup-models.sh first" >&2
    exit 1
fi
cargo test --test chaos -- --nocapture --test-threads 1 2>&1 | grep -E "^(round|chaos:|test |thread|  )|panicked|FAILED|error" 
