#pragma once
#include <CLI/CLI.hpp>

// The benchmarks that add_bench_command registers under `bench`, each from its own file.
namespace ile::lab {

// bench classify (bench_classify.cpp).
void add_classify_benchmark(CLI::App& bench);
// bench data (bench_datasets.cpp).
void add_data_benchmark(CLI::App& bench);
// bench step and bench project-core50 (bench_step.cpp).
void add_step_benchmarks(CLI::App& bench);
// bench dist (bench_dist.cpp).
void add_dist_benchmark(CLI::App& bench);
// bench contention (bench_contention.cpp).
void add_contention_benchmark(CLI::App& bench);

}  // namespace ile::lab
