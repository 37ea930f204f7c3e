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

}  // namespace ile::cli
