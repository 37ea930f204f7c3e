#pragma once
#include "ile/io/output.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace ile {
class Recognizer;
}

// What the benchmarks share: their synthetic views, their JSON output, and the PyTorch they compare against.
namespace ile::lab {

// A BGR view of `label`'s object (its colour and shape fixed by the label and seed) on a random background with
// noise: synthetic data for benchmarks, whose accuracy means nothing.
cv::Mat synthetic_view(int label, std::size_t index, int side, std::uint64_t seed);

// A benchmark's `--out FILE [--force]`: JSON that names its benchmark ({"bench": "step", ...}), which a later --out
// replaces. stage() checks the target before the benchmark runs, so a bad --out fails at once, not after it.
class BenchJsonOut {
 public:
  BenchJsonOut() = default;
  // A copy (options copied for a sub-measurement) names the same --out but is not staged.
  BenchJsonOut(const BenchJsonOut& other) : out_(other.out_), force_(other.force_) {}
  BenchJsonOut& operator=(const BenchJsonOut& other) {
    out_ = other.out_;
    force_ = other.force_;
    staged_.reset();
    return *this;
  }
  void add_options(CLI::App& command);
  void stage() const;
  // Writes `result` with its "bench" name into the staged --out (if one was given) and prints "wrote FILE".
  void write(nlohmann::json result, const std::string& bench) const;

 private:
  std::filesystem::path out_;
  bool force_ = false;
  mutable std::optional<io::StagedOutput> staged_;  // the run's, not an option: the options stay const
};

// The Python that benchmarks compare against: $ILE_PYTHON, else /usr/bin/python3 (which has torch here).
std::string python_binary();
// Where scripts/ is: $ILE_SOURCE_DIR (CTest sets it), else the working directory.
std::string source_dir();

// A shell command's exit status and what it printed on stdout (add 2>&1 for stderr too).
struct CommandOutput {
  int status = 0;  // the shell's exit status, as pclose's WEXITSTATUS
  std::string output;
};
// Runs `command` with /bin/sh and waits for it. Throws std::runtime_error when it cannot be started.
CommandOutput run_command(const std::string& command);

// The loads a benchmark measures beside: "alone" (none), "busy-thread" (one single-thread busy loop),
// "two-busy-threads", "libtorch-job" (2 LibTorch threads with OpenMP's default wait policy, like any job that
// ignores the load).
inline constexpr const char* kLoadsHelp =
    "busy-thread (one single-thread busy loop), two-busy-threads, libtorch-job (2 LibTorch threads with OpenMP's "
    "default wait policy)";
// While it lives, the competitor processes of `load` run (each `ile bench contention --competitor KIND`, which
// dies with its parent); the constructor gives them a second to start.
class Competitors {
 public:
  explicit Competitors(const std::string& load);
  ~Competitors();
  Competitors(const Competitors&) = delete;
  Competitors& operator=(const Competitors&) = delete;

 private:
  std::vector<int> pids_;
};
// A competitor's loop ("spin" or "torch"), until killed.
[[noreturn]] void run_competitor(const std::string& kind);

// A Recognizer's per-call latency, ms: `repeats` timed classify calls, one image each, after 1.5 s of untimed ones
// in which threads = auto has followed the load (it looks once a second), as a robot's recogniser that has been
// running beside that load. The calls follow one another, or start one `period` apart (a camera's rate: between
// frames other work takes the caches, so each call starts colder).
struct Latencies {
  double p50 = 0, p99 = 0, images_per_second = 0;
  int threads_at_end = 0;
};
Latencies classify_latencies(Recognizer& recognizer, const std::vector<cv::Mat>& images, int repeats,
                             std::chrono::duration<double> period = {});

}  // namespace ile::lab
