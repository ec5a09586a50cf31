#!/usr/bin/env bash
# The whole test suite: unit tests, integration tests (some read ../shared/ when it is
# present beside the checkout) and a smoke run of every benchmark.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --locked --all-targets "$@"
