#include "runtime.h"

#include <ATen/Context.h>
#include <ATen/Parallel.h>
#include <malloc.h>
#include <opencv2/core/utility.hpp>

#include <fstream>
#include <thread>

namespace ile::cli {

namespace {

// glibc refuses mmap thresholds above half its 64 MiB heap size.
constexpr int kMmapThreshold = 32 << 20;
constexpr int kTrimThreshold = 1 << 30;

bool allocator_tuned() {
  const char* setting = std::getenv("ILE_MALLOC");
  return setting == nullptr || std::string(setting) != "default";
}

}  // namespace

void configure_allocator() {
  if (!allocator_tuned()) return;
  mallopt(M_MMAP_THRESHOLD, kMmapThreshold);
  mallopt(M_TRIM_THRESHOLD, kTrimThreshold);
  // Blocks above the threshold's 32 MiB cap (a batch of 64 at 128 px has such activations) would still be
  // mmapped, and faulted in, on every use: no mmap at all keeps them in the heap too.
  mallopt(M_MMAP_MAX, 0);
}

std::string allocator_summary() {
  if (!allocator_tuned()) return "glibc malloc defaults (ILE_MALLOC=default)";
  return "glibc malloc, mmap threshold " + std::to_string(kMmapThreshold >> 20) + " MiB, trim threshold " +
         std::to_string(kTrimThreshold >> 20) + " MiB, no mmap";
}

std::string malloc_environment() {
  if (!allocator_tuned()) return "";
  return "MALLOC_MMAP_THRESHOLD_=" + std::to_string(kMmapThreshold) +
         " MALLOC_TRIM_THRESHOLD_=" + std::to_string(kTrimThreshold) + " MALLOC_MMAP_MAX_=0";
}

void configure_numerics() {
  if (flush_denormals()) at::globalContext().setFlushDenormal(true);
}

bool flush_denormals() {
  const char* setting = std::getenv("ILE_DENORMALS");
  return setting == nullptr || std::string(setting) != "keep";
}

int configure_threads(int threads) {
  if (threads < 0) throw CLI::ValidationError("--threads", "must be 0 (all cores) or positive");
  if (threads == 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  at::set_num_threads(threads);  // also sets OpenMP's count, which OpenBLAS follows
  cv::setNumThreads(1);
  return threads;
}

CLI::Option* add_threads_option(CLI::App& command, int& threads, const std::string& name) {
  return command.add_option(name, threads, "compute threads for LibTorch, OpenMP and BLAS (0 = all cores)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
}

std::string loaded_blas_library() {
  std::ifstream maps("/proc/self/maps");
  std::string line;
  while (std::getline(maps, line)) {
    const auto slash = line.find('/');
    if (slash == std::string::npos) continue;
    const std::string path = line.substr(slash);
    const std::string file = path.substr(path.rfind('/') + 1);
    if (file.rfind("libblas.so", 0) == 0 || file.rfind("libopenblas", 0) == 0 || file.rfind("libmkl_rt", 0) == 0)
      return path;
  }
  return "none mapped";
}

std::vector<CLI::ConfigItem> SectionedConfig::from_config(std::istream& input) const {
  const std::vector<CLI::App*> given = root_.get_subcommands();
  if (given.empty()) throw CLI::ConfigError("--config needs a subcommand that takes it, e.g. `ile run --config F`");
  std::vector<CLI::ConfigItem> flat;
  for (CLI::ConfigItem item : CLI::ConfigTOML::from_config(input)) {
    if (item.name == "++" || item.name == "--") continue;  // section markers: only subcommands use them
    item.name = item.fullname();
    item.parents = {given.front()->get_name()};
    flat.push_back(std::move(item));
  }
  return flat;
}

void add_config_option(CLI::App& root) {
  root.set_config("--config", "", "run, ablate, forgetting: TOML file whose [section] keys set --section.key");
  root.config_formatter(std::make_shared<SectionedConfig>(root));
  root.allow_config_extras(CLI::config_extras_mode::error);
}

}  // namespace ile::cli
