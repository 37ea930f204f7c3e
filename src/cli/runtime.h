#pragma once
#include "ile/data/clock.h"

#include <CLI/CLI.hpp>

#include <chrono>
#include <string>

// Process-wide settings every subcommand applies before doing work.
namespace ile::cli {

// Keeps freed blocks in the heap: glibc otherwise returns large blocks to the OS on every free and each
// training step page-faults its tensors in again, which is very slow on these VMs. ILE_MALLOC=default in the
// environment leaves glibc's defaults, to measure the difference.
void configure_allocator();
std::string allocator_summary();
// The same settings as environment assignments for a child process ("MALLOC_...=N ..."), or "" when off.
std::string malloc_environment();

// Flushes denormal floats to zero (CPU FTZ/DAZ, as torch.set_flush_denormal(True)): a randomly initialised
// CNN on real images produces denormal activations that make inference about 7x slower here. Values below
// 1.2e-38 become 0, so embeddings can differ in the last bits. ILE_DENORMALS=keep in the environment keeps
// them, to measure the difference. Before any compute thread starts, so that threads inherit the mode.
void configure_numerics();
bool flush_denormals();

// LibTorch starts with one thread here and OpenCV runs its own pool: give LibTorch (and OpenMP, which
// OpenBLAS uses) `threads` and keep OpenCV to one so that the two pools do not fight. 0 = $OMP_NUM_THREADS
// where set (ile launch sets each rank's share), else all cores; kAutoThreads = the cores other processes
// leave idle, followed as they change (see adapt_threads). Returns the threads set now.
int configure_threads(int threads);
inline constexpr int kAutoThreads = -1;
// Whether configure_threads was given kAutoThreads.
bool threads_follow_load();
// With threads = auto, at most once a second: sets LibTorch's threads to the cores that other processes left
// idle since the last call (at least 1). OpenMP threads that outnumber the free cores spin waiting for peers
// the scheduler parked (about 30x slower here); one fewer thread only loses that core. Otherwise nothing.
void adapt_threads();
// Cores' worth of CPU time that processes other than this one used over the last `window`, from /proc/stat
// less this process's own time (/proc/self/stat).
double cores_used_by_others(std::chrono::milliseconds window);

// A number in [low, high] (an end in `open_ends` "(" or ")" is excluded), finite, written in full: "-1" for a
// count, "nan" for a rate or 2^64 for a size are refused naming the option, before anything runs.
CLI::Validator within(double low, double high, const std::string& open_ends = "");
// A whole number in [low, high].
CLI::Validator count_within(double low, double high);
// A number between `low` and `high`, each end excluded where open; a whole one if `whole`.
CLI::Validator bounded(double low, double high, bool open_low, bool open_high, bool whole);

// Adds --force to a command that writes --out: replace an existing target that is not what it writes.
CLI::Option* add_force_flag(CLI::App& command, bool& force);

// Adds `--threads` (or `name`) to a subcommand, defaulting to 0 = all cores; "auto" gives kAutoThreads.
CLI::Option* add_threads_option(CLI::App& command, int& threads, const std::string& name = "--threads");

// The BLAS shared library actually mapped into this process, read from /proc/self/maps.
std::string loaded_blas_library();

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
