#!/usr/bin/env bash
# Re-runs the jobs whose pictures the README shows and copies them into scripts/figures/.
set -euo pipefail
cd "$(dirname "$0")/.."
build/ile run --config configs/default.toml --output.dir runs/readme-default
cp runs/readme-default/accuracy.png scripts/figures/default-accuracy.png
