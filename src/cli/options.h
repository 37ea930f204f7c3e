#pragma once
#include "ile/data/clock.h"
#include "ile/runtime/threads.h"

#include <CLI/CLI.hpp>

#include <chrono>
#include <string>

// What every subcommand shares: number validators, --threads, --force and TOML config files. The process
// settings themselves are the runtime stage's (ile/runtime/threads.h), which the cli uses as its own.
namespace ile::cli {

// A number in [low, high] (an end in `open_ends` "(" or ")" is excluded), finite, written in full: "-1" for a
// count, "nan" for a rate or 2^64 for a size are refused naming the option, before anything runs.
CLI::Validator within(double low, double high, const std::string& open_ends = "");
// A whole number in [low, high].
CLI::Validator count_within(double low, double high);
// A number between `low` and `high`, each end excluded where open; a whole one if `whole`.
CLI::Validator bounded(double low, double high, bool open_low, bool open_high, bool whole);

// Adds --force to a command that writes --out: replace an existing target that is not what it writes.
CLI::Option* add_force_flag(CLI::App& command, bool& force);

// Adds `--threads` (or `name`) to a subcommand, defaulting to `threads` (0 = all cores); "auto" gives
// runtime::kAutoThreads.
CLI::Option* add_threads_option(CLI::App& command, int& threads, const std::string& name = "--threads");
// `--threads` of a command that only infers (embed, classify, teach): `auto` by default, since such commands
// run beside other work; it sets `threads` to runtime::kAutoThreads.
CLI::Option* add_inference_threads_option(CLI::App& command, int& threads);

// TOML config files (read by toml++; errors give file:line:column) whose [section] tables map onto the
// --section.key options of the subcommand given on the command line (CLI11 reads config files for the root
// app only, so the root routes each key).
class SectionedConfig : public CLI::ConfigTOML {
 public:
  explicit SectionedConfig(const CLI::App& root) : root_(root) {}
  std::vector<CLI::ConfigItem> from_config(std::istream& input) const override;

 private:
  const CLI::App& root_;
};

// Installs --config on the root app; subcommands that take it must `fallthrough()`.
void add_config_option(CLI::App& root);

inline constexpr const char* kConfigFooter =
    "Config: --config FILE.toml reads [section] key = value pairs for the --section.key options above;\n"
    "options given on the command line win. Unknown keys are errors.";

}  // namespace ile::cli
