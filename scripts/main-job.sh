#!/usr/bin/env bash
# The main job that ./setup.sh ends with. Until the `foundit` pipeline exists it is the simulator:
# generate the built-in apartment world, render its trajectory and write the ground truth to out/sim/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OUT=${OUT:-out/sim}
cargo run --release -q -p sim --example world -- --seed 0 --out "$OUT"
echo "main job done: see $OUT/"
