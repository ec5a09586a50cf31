#!/usr/bin/env bash
# The page's delays as a user feels them, in release, in headless Chromium: GET / to a
# usable page, submit to the first candidates, click to the explanation drawn. 500
# validation places (../shared/data/street360loc) are imported first; every query is a
# novel validation description. Prints medians and maxima of T2G_UI_RUNS runs (default 10),
# without keys and then with keys on, and the CPU model.
#
#   scripts/ui-timing.sh            # ~1 min after the release build
#   T2G_UI_RUNS=30 scripts/ui-timing.sh
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-models.sh
echo "ui-timing: CPU $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -n 1), $(nproc) cores"
for keys in 0 1; do
  T2G_UI_KEYS=$keys cargo test --release --locked --test ui_browser -- --ignored --exact ui_timing --nocapture 2>&1 |
    grep -E '^ui-timing:|panicked|^error' || { echo "ui-timing: the run failed"; exit 1; }
done
