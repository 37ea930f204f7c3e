#pragma once
#include <CLI/CLI.hpp>

// Each subcommand registers its options and callback on the root app.
namespace ile::cli {

void add_run_command(CLI::App& app);
void add_ablate_command(CLI::App& app);
void add_forgetting_command(CLI::App& app);
void add_info_command(CLI::App& app);
void add_report_command(CLI::App& app);
void add_bench_command(CLI::App& app);
// bench core50, bench mhri and bench data, under `bench`.
void add_dataset_benchmarks(CLI::App& bench);
// bench step and bench project-core50, under `bench`.
void add_step_benchmarks(CLI::App& bench);
// bench dist, under `bench`.
void add_dist_benchmark(CLI::App& bench);
void add_contention_benchmark(CLI::App& bench);
void add_data_command(CLI::App& app);
// export, classify and teach on `app`, and bench classify under `bench`.
void add_export_commands(CLI::App& app, CLI::App& bench);
void add_vocab_command(CLI::App& app);
void add_weights_command(CLI::App& app);
void add_embed_command(CLI::App& app);

}  // namespace ile::cli
