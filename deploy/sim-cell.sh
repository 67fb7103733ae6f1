#!/usr/bin/env bash
# One-line simulated cell: build everything, then launch the default scenario.
#   deploy/sim-cell.sh [extra bgbg launch options, e.g. --seed 3 --speed 5]
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --workspace --quiet
exec target/debug/bgbg launch --scenario scenarios/square.toml "$@"
