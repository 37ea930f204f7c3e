#!/usr/bin/env bash
# Re-runs the jobs whose tables and pictures the README shows and copies the pictures into scripts/figures/.
# About 20 minutes on 2 cores: the default job, then the Fashion-MNIST ablation and forgetting probe.
set -euo pipefail
cd "$(dirname "$0")/.."
build/ile run --config configs/default.toml --output.dir runs/readme-default --overwrite
cp runs/readme-default/accuracy.png scripts/figures/default-accuracy.png
for picture in accuracy_matrix confusion per_class; do
  cp runs/readme-default/$picture.png scripts/figures/default-$picture.png
done
build/ile ablate --config configs/ablation-fashion.toml --output.dir runs/readme-ablation
cp runs/readme-ablation/accuracy.png scripts/figures/ablation-accuracy.png
cp runs/readme-ablation/time.png scripts/figures/ablation-time.png
build/ile forgetting --config configs/ablation-fashion.toml --output.dir runs/readme-forgetting
cp runs/readme-forgetting/forgetting.png scripts/figures/forgetting.png
cat runs/readme-ablation/ablation.md runs/readme-forgetting/forgetting.md
