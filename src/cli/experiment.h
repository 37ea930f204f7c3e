#pragma once
#include "ile/data/core50.h"
#include "ile/data/fashion_mnist.h"
#include "ile/descriptors/factory.h"
#include "ile/eval/evaluator.h"
#include "ile/experiment/variant.h"
#include "ile/io/checkpoint.h"
#include "ile/learner/learner.h"
#include "ile/train/finetuner.h"

#include "distributed.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

// What `ile run`, `ile ablate` and `ile forgetting` share: the configuration keys and one learning run of a
// variant of thesis Ch. 8 on a stream.
namespace ile::cli {

struct ExperimentConfig {
  std::string source = "fashion_mnist";
  std::filesystem::path manifest;
  data::FashionMnistConfig fashion;
  data::Core50Config core50;        // its `root` is also the MHRI root; its pack comes from `pack`
  std::filesystem::path pack;       // images from `ile data pack` instead of files
  std::size_t test_subsample = 1;   // intermediate steps score every n-th test sample
  bool full_test_at_end = true;
  descriptors::DescriptorConfig descriptor;
  std::string variant = "inc+d";  // one of experiment::variant_names()
  train::FinetuneConfig finetune;
  int offline_epochs = 50;
  double offline_lr = 1e-3;
  std::size_t cap = 20;
  std::string policy = "closest";
  std::string metric = "euclidean";
  int k = 5;
  int n_updates = 5;
  float unknown_distance = 0;
  std::uint64_t seed = 0;
  int threads = 0;
  std::filesystem::path output_dir = "runs/default";
  std::size_t checkpoint_every = 1;  // 0 = no checkpoints
  std::size_t checkpoint_keep = 2;
  std::filesystem::path resume;      // a run's output.dir to continue from its newest valid checkpoint
  bool overwrite = false;            // replace an earlier run's files in output.dir instead of refusing
  std::size_t seeds = 1;             // --seeds: runs per variant, the i-th with every seed moved by i
  std::vector<int> data_runs = {0};  // --data.run: the CORe50 runs to learn, one after another
  bool quiet = false;                // --quiet: no progress line
  DistOptions dist;                  // --dist.*: the ranks that run this experiment together
};

// Benchmark commands also accept their data options by short names (--root for --data.root, ...).
enum class DataAliases { none, core50, mhri };

void add_experiment_options(CLI::App& command, ExperimentConfig& config, DataAliases aliases = DataAliases::none);
// Every --section.key option of `command` with its effective value, nested as {"section": {"key": value}}.
nlohmann::json effective_config(const CLI::App& command);
// effective_config with the seeds, data.run and output.dir of `config` (a repetition's, which --seeds and
// --data.run move away from the flags).
nlohmann::json experiment_config(const CLI::App& command, const ExperimentConfig& config);

// --seeds N, for run, ablate, forgetting and bench mhri.
void add_seeds_option(CLI::App& command, ExperimentConfig& config);
// The repetitions of an experiment: each CORe50 run of --data.run (0-9 gives ten) times each of --seeds, runs
// outer. The i-th seed (from 0) has run.seed, train.seed and data.seed each moved by i. Throws
// CLI::ValidationError, before anything runs, when a moved seed would pass kMaxSeed, or for several data runs of
// a source other than core50.
std::vector<ExperimentConfig> repetitions(const ExperimentConfig& config);
// "run 3 seed 5" (the parts that vary), empty for an experiment of one repetition.
std::string repetition_name(const ExperimentConfig& config, const ExperimentConfig& one);
// For each repetition: logs its name, loads its stream and calls `learn`. Returns the last stream's
// description. For forgetting, whose probes share each repetition's stream.
std::string for_each_repetition(const ExperimentConfig& config,
                                const std::function<void(const ExperimentConfig& one, const data::Stream& stream)>& learn);
// Logs "repetition i/N: run 3 seed 5 (run.seed ..., train.seed ..., data.seed ...)" when there are several.
void log_repetition(const ExperimentConfig& config, std::size_t i, std::size_t count, const ExperimentConfig& one);
// Where a repetition writes below `dir`: `dir` itself for one, else dir/run-<N>/ for several data runs, then
// seed-<run.seed>/ for several seeds.
std::filesystem::path repetition_folder(const std::filesystem::path& dir, const ExperimentConfig& config,
                                        const ExperimentConfig& one);

// The stream of data.source; mhri is a set of folds, see load_folds.
data::Stream load_stream(const ExperimentConfig& config);
// Leave-one-user-out folds of data.source = mhri (a <user>/<label>/ tree) or manifest (by its group column).
std::vector<data::Stream> load_folds(const ExperimentConfig& config);
eval::TestSchedule test_schedule(const ExperimentConfig& config);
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
  nlohmann::json config;  // the effective config, stored in each checkpoint
  std::optional<io::Checkpoint> resume;
};

// Learns `stream` as `variant` prescribes (what +r finetunes on included). Logs one line per step.
VariantRun run_variant(const data::Stream& stream, const ExperimentConfig& config, const experiment::Variant& variant,
                       Checkpointing* checkpointing = nullptr);

nlohmann::json memory_table(const VariantRun& run);

// --resume DIR and --overwrite, for the commands that run_experiment serves.
void add_resume_option(CLI::App& command, ExperimentConfig& config);

// `ile run` and `ile bench core50`: learn data.source's stream as learner.variant and write results; returns
// the results.json document (of the last repetition; null on ranks that do not write). With several
// repetitions (--seeds N, --data.run 0-9), each goes to its repetition_folder (--resume continues the
// unfinished ones) and output.dir/seeds.md (runs.md for several data runs), .csv and .png compare them; with
// --dist.mode jobs each rank learns whole repetitions.
nlohmann::json run_experiment(const CLI::App& command, const ExperimentConfig& config);

}  // namespace ile::cli
