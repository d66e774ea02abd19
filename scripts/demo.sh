#!/usr/bin/env bash
# A new user's first command: set everything up, then run the whole pipeline on synthetic
# recordings (`tracekit demo`), writing into demo-out/ (or the folder given as $1).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# The demo clears a folder an earlier demo left (it marks its own), and refuses any other.
out="${1:-demo-out}"
./target/debug/tracekit demo --out "$out"
