#pragma once
#include "ile/io/output.h"

#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>

#include <cstddef>
#include <cstdint>
#include <string>

// What the benchmarks share: their synthetic views, their JSON output, and the PyTorch they compare against.
namespace ile::lab {

// A BGR view of `label`'s object (its colour and shape fixed by the label and seed) on a random background with
// noise: synthetic data for benchmarks, whose accuracy means nothing.
cv::Mat synthetic_view(int label, std::size_t index, int side, std::uint64_t seed);

// A benchmark's --out: JSON that names its benchmark ({"bench": "step", ...}), which a later --out replaces.
io::OutputKind bench_json_output();
// Writes `result` with its "bench" name into a staged --out, renames it into place and prints "wrote FILE".
void write_bench_json(io::StagedOutput& out, nlohmann::json result, const std::string& bench);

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

}  // namespace ile::lab
