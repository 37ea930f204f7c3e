#!/usr/bin/env bash
# Re-runs the jobs whose tables and pictures the README shows and copies the pictures into scripts/figures/.
# About 30 minutes on 2 cores: the default job, the Fashion-MNIST ablation over 3 seeds, the forgetting probe
# the soak and the shared-CPU benchmark.
set -euo pipefail
cd "$(dirname "$0")/.."
build/ile run --config configs/default.toml --output.dir runs/readme-default --overwrite
cp runs/readme-default/accuracy.png scripts/figures/default-accuracy.png
for picture in accuracy_matrix confusion per_class; do
  cp runs/readme-default/$picture.png scripts/figures/default-$picture.png
done
build/ile ablate --config configs/ablation-fashion.toml --seeds 3 --output.dir runs/readme-ablation
cp runs/readme-ablation/accuracy.png scripts/figures/ablation-accuracy.png
cp runs/readme-ablation/time.png scripts/figures/ablation-time.png
build/ile forgetting --config configs/ablation-fashion.toml --output.dir runs/readme-forgetting
cp runs/readme-forgetting/forgetting.png scripts/figures/forgetting.png
/usr/bin/python3 scripts/soak.py --threads 1 --out runs/readme-soak
cp runs/readme-soak/soak.png scripts/figures/soak.png
mkdir -p runs/bench
build/ile bench contention --out runs/bench/contention.json --force
cat runs/readme-ablation/ablation.md runs/readme-forgetting/forgetting.md
