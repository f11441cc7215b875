#!/usr/bin/env bash
# The main job that ./setup.sh ends with: the FOUND-IT demo on the built-in simulated apartment.
# It maps the world with the simulator's oracle models (MiniLM-L6 as the label embedder), answers the
# default object, region and path queries and writes metrics.json and the map to out/demo/.
# It also writes the simulator's own ground truth (tasks YAML, rooms, trajectory, renders) to out/sim/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
cargo run --release -q -p sim --example world -- --seed 0 --out out/sim
cargo run --release -q -p foundit -- demo --seed 0 --out out/demo
echo "main job done: see out/demo/metrics.json (and out/sim/ for the ground truth)"
