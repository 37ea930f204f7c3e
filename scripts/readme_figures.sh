#!/usr/bin/env bash
# Runs every job whose figures the README shows, into runs/readme/, then writes the README's tables from their
# JSON (scripts/readme_tables.py) and copies its pictures into scripts/figures/. Run it alone on the machine:
# the timings are void beside another CPU-bound job, and as root (bench dist --hosts netns makes two network
# namespaces). 26 min on 2 cores of an AVX-512 EPYC (2026-12-21).
#
#   scripts/readme_figures.sh            # SEEDS=N (default 1): the ablation's seeds, for its std column
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=${SEEDS:-1}
out=runs/readme
ile=build/ile
rm -rf "$out"  # this script's own folder: every figure comes from this run
mkdir -p "$out"

# The CPU and the date; the ISA and threads are the main job's own (its results.json `runtime`).
/usr/bin/python3 - "$out/machine.json" <<'PY'
import datetime, json, sys
cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
json.dump({"date": datetime.date.today().isoformat(), "cpu": cpu}, open(sys.argv[1], "w"))
PY

$ile run --config configs/default.toml --output.dir "$out/default"
$ile ablate --config configs/ablation-fashion.toml --seeds "$seeds" --output.dir "$out/ablation"
$ile forgetting --config configs/ablation-fashion.toml --output.dir "$out/forgetting"
$ile bench knn --out "$out/knn.json" --force
$ile bench encoder --arch mobilenet_v2 --size 128 --batch 32 --iterations 15 --out "$out/encoder.json" --force
$ile bench step --size 128 --views 1200 --epochs-all 5 --compare true --repeats 1 --out "$out/step.json" --force
$ile bench project-core50 --filelists ../shared/data/core50 --scenario nicv2_79 --run 0 \
  --costs "$out/step.json" --out "$out/project.json" --force
$ile bench dist --size 128 --views 256 --epochs 1 --repeats 2 --hosts netns --projection "$out/project.json" \
  --out "$out/dist.json" --force
$ile bench contention --out "$out/contention.json" --force
$ile export --with-views --checkpoint "$out/default/checkpoints/step-000005.h5" --out "$out/bundle"
$ile bench classify --bundle "$out/bundle" --out "$out/classify.json" --force
$ile bench classify --bundle "$out/bundle" --threads 2 --out "$out/classify-fixed.json" --force
$ile bench ros --bundle "$out/bundle" --out "$out/ros.json" --force

/usr/bin/python3 scripts/readme_tables.py --runs "$out"
cp "$out/default/accuracy.png" scripts/figures/default-accuracy.png
cp "$out/default/accuracy_matrix.png" scripts/figures/default-accuracy_matrix.png
cp "$out/ablation/accuracy.png" scripts/figures/ablation-accuracy.png
cp "$out/ablation/time.png" scripts/figures/ablation-time.png
cp "$out/forgetting/forgetting.png" scripts/figures/forgetting.png
scripts/readme_keys.sh "$ile"
