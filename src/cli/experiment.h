#pragma once
#include "ile/eval/evaluator.h"
#include "ile/experiment/spec.h"
#include "ile/io/checkpoint.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

// What `ile run`, `ile ablate`, `ile forgetting` and the dataset benchmarks share: the flags of an
// experiment::ExperimentSpec, and one learning run of it with progress, logs and checkpoints.
namespace ile::cli {

// An experiment as the command line gives it: the spec, and how this invocation runs it.
struct ExperimentOptions {
  experiment::ExperimentSpec spec;
  std::filesystem::path resume;  // a run's output.dir to continue from its newest valid checkpoint
  bool overwrite = false;        // replace an earlier run's files in output.dir instead of refusing
  bool quiet = false;            // --quiet: no progress line
};

// Benchmark commands also accept their data options by short names (--root for --data.root, ...).
enum class DataAliases { none, core50, mhri };

// Every key of the spec as a --section.key flag (and config file key), with its help, default and range. The
// rules between keys (experiment::validate) are checked when the command starts, after the config file.
void add_experiment_options(CLI::App& command, ExperimentOptions& options, DataAliases aliases = DataAliases::none);

// --seeds N, for run, ablate, forgetting and bench mhri.
void add_seeds_option(CLI::App& command, experiment::ExperimentSpec& spec);
// For each repetition: logs its name, loads its stream and calls `learn`. Returns the last stream's
// description. For forgetting, whose probes share each repetition's stream.
std::string for_each_repetition(const experiment::ExperimentSpec& spec,
                                const std::function<void(const experiment::ExperimentSpec& one,
                                                         const data::Stream& stream)>& learn);
// Logs "repetition i/N: run 3 seed 5 (run.seed ..., train.seed ..., data.seed ...)" when there are several.
void log_repetition(const experiment::ExperimentSpec& spec, std::size_t i, std::size_t count,
                    const experiment::ExperimentSpec& one);

// Process settings that can change timings (and, for denormals and the oneDNN ISA, the last bits of results).
nlohmann::json runtime_json(int threads);

struct VariantRun {
  std::string variant;
  eval::RunRecord record;
  std::string descriptor;  // the descriptor's summary
  double network_mb = 0;   // parameters of a CNN descriptor (thesis Table 8.4), 0 for static ones
  double peak_rss_mb = 0;  // of this variant's run
};

// Where a run writes its checkpoints and, when resuming, the one it continues from.
struct Checkpointing {
  io::CheckpointFolder folder;
  std::size_t every = 1;
  nlohmann::json config;  // the spec, stored in each checkpoint
  std::optional<io::Checkpoint> resume;
};

// Learns `stream` through experiment::build_pipeline(spec), logging one line per step and, unless `quiet`,
// a progress line.
VariantRun run_variant(const data::Stream& stream, const experiment::ExperimentSpec& spec, bool quiet,
                       Checkpointing* checkpointing = nullptr);

nlohmann::json memory_table(const VariantRun& run);

// --resume DIR and --overwrite, for the commands that run_experiment serves.
void add_resume_option(CLI::App& command, ExperimentOptions& options);

// `ile run` and `ile bench core50`: learn data.source's stream as learner.variant and write results; returns
// the results.json document (of the last repetition; null on ranks that do not write). With several
// repetitions (--seeds N, --data.run 0-9), each goes to its repetition_folder (--resume continues the
// unfinished ones) and output.dir/seeds.md (runs.md for several data runs), .csv and .png compare them; with
// --dist.mode jobs each rank learns whole repetitions.
nlohmann::json run_experiment(const CLI::App& command, const ExperimentOptions& options);

}  // namespace ile::cli
