#!/usr/bin/env bash
# The main job on a fresh machine: build t2g and run the scene-graph pipeline on the example
# place (docs/examples/place.json): parse one description, merge the place's four frames,
# print the merged graph's statistics.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked --bin t2g
t2g=target/release/t2g
echo "== t2g graph parse < docs/examples/description.txt"
"$t2g" graph parse < docs/examples/description.txt
echo "== t2g graph merge < docs/examples/place.json"
"$t2g" graph merge < docs/examples/place.json | tee /tmp/t2g-example-place.json
echo "== t2g graph stats (merged place graph)"
"$t2g" graph stats < /tmp/t2g-example-place.json
