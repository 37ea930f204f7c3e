#pragma once
#include <CLI/CLI.hpp>

// The lab: benchmarks and synthetic data, apart from the product. The `ile` executable registers these commands
// next to the product's (src/cli); no product library calls into the lab.
namespace ile::lab {

// `ile bench`: knn, encoder, classify, core50, mhri, data, step, project-core50, dist and contention.
void add_bench_command(CLI::App& app);
// `ile data synth-core50`, under the product's `ile data`.
void add_synth_core50_command(CLI::App& data);

}  // namespace ile::lab
