#pragma once
#include <CLI/CLI.hpp>

// Each product subcommand registers its options and callback on the root app (the lab's: ile/lab/commands.h).
namespace ile::cli {

void add_run_command(CLI::App& app);
void add_ablate_command(CLI::App& app);
void add_forgetting_command(CLI::App& app);
void add_info_command(CLI::App& app);
void add_report_command(CLI::App& app);
void add_data_command(CLI::App& app);
// export, classify and teach.
void add_export_commands(CLI::App& app);
void add_vocab_command(CLI::App& app);
void add_weights_command(CLI::App& app);
void add_embed_command(CLI::App& app);
void add_launch_command(CLI::App& app);
// `bench core50` and `bench mhri`: the thesis's CORe50 and MHRI protocols (experiment::run_plan and
// leave_one_out_plan), which the lab's `ile bench` lists among its measurements.
void add_core50_command(CLI::App& bench);
void add_mhri_command(CLI::App& bench);

}  // namespace ile::cli
