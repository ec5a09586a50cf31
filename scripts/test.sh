#!/usr/bin/env bash
# The whole test suite: unit tests, integration tests (some read ../shared/ when it is
# present beside the checkout) and a smoke run of every benchmark.
#
# Every target runs even when one fails (--no-fail-fast), and the last line is the sum over
# all targets, alone on its line: `N passed, N failed`. The exit status is cargo's.
#
# `T2G_SIMD=off scripts/test.sh` runs the same suite on the portable vector kernels instead
# of the AVX2 ones (src/simd.rs); CI runs both. Extra arguments go to `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."
# The phrase-encoder tests and bench need models/encoder/ (idempotent; ~1 s when installed).
scripts/setup-models.sh

# The browser tests (tests/ui_browser.rs) drive Debian's headless Chromium over WebDriver.
# As root, install them when missing; otherwise say what to install (the tests never skip).
if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: installing chromium and chromium-driver for the browser tests"
    (apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium chromium-driver >/dev/null; })
  else
    echo "test.sh: the browser tests need chromium and chromium-driver; run as root or: sudo apt-get install chromium chromium-driver" >&2
    exit 1
  fi
fi

# The PostgreSQL tests (tests/store.rs, tests/postgres_service.rs) start Debian's server
# from /usr/lib/postgresql/*/bin (initdb is not on PATH) as the postgres user. As root,
# install it when missing; otherwise say what to install (the tests never skip).
if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || ! id postgres >/dev/null 2>&1; then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: installing postgresql for the PostgreSQL tests"
    (apt-get install -y -q --no-install-recommends postgresql >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q --no-install-recommends postgresql >/dev/null; })
  else
    echo "test.sh: the PostgreSQL tests need Debian's postgresql; run as root or: sudo apt-get install postgresql" >&2
    exit 1
  fi
fi

echo "test.sh: vector kernels T2G_SIMD=${T2G_SIMD:-auto}; CPU: $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo 2>/dev/null | head -n 1)"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
set +e
cargo test --locked --all-targets --no-fail-fast "$@" 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
set -e

# "test result: ok. 203 passed; 0 failed; 0 ignored; ..." once per target.
sum() {
  grep -E '^test result: ' "$log" | grep -oE "[0-9]+ $1;" | awk '{ s += $1 } END { print s + 0 }'
}
passed=$(sum passed)
failed=$(sum failed)
if [ "$status" -ne 0 ] && [ "$failed" -eq 0 ]; then
  echo "test.sh: cargo test failed (exit $status) without a failing test: a build error or a crashed test binary, see above"
fi
echo "$passed passed, $failed failed"
exit "$status"
