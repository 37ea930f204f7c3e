#pragma once
#include <CLI/CLI.hpp>

#include <string>

// Process-wide settings every subcommand applies before doing work.
namespace ile::cli {

// Keeps freed blocks in the heap: glibc otherwise returns large blocks to the OS on every free and each
// training step page-faults its tensors in again, which is very slow on these VMs.
void configure_allocator();
std::string allocator_summary();

// LibTorch starts with one thread here and OpenCV runs its own pool: give LibTorch (and OpenMP, which
// OpenBLAS uses) `threads` and keep OpenCV to one so that the two pools do not fight. 0 = all cores.
int configure_threads(int threads);

// Adds `--threads` (or `name`) to a subcommand, defaulting to 0 = all cores.
CLI::Option* add_threads_option(CLI::App& command, int& threads, const std::string& name = "--threads");

// The BLAS shared library actually mapped into this process, read from /proc/self/maps.
std::string loaded_blas_library();

// TOML config files whose [section] tables map onto the options --section.key of one subcommand.
class SectionedConfig : public CLI::ConfigTOML {
 public:
  explicit SectionedConfig(std::string subcommand) : subcommand_(std::move(subcommand)) {}
  std::vector<CLI::ConfigItem> from_config(std::istream& input) const override;

 private:
  std::string subcommand_;
};

}  // namespace ile::cli
