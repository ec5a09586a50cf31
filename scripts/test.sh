#!/usr/bin/env bash
# The whole test suite: unit tests, integration tests (some read ../shared/ when it is
# present beside the checkout) and a smoke run of every benchmark.
set -euo pipefail
cd "$(dirname "$0")/.."
# The phrase-encoder tests and bench need models/encoder/ (idempotent; ~1 s when installed).
scripts/setup-models.sh
cargo test --locked --all-targets "$@"
