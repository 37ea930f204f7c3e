#pragma once
#include "ile/data/core50.h"
#include "ile/data/fashion_mnist.h"
#include "ile/descriptors/factory.h"
#include "ile/dist/world.h"
#include "ile/experiment/spec_error.h"
#include "ile/experiment/variant.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/finetuner.h"

#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

// An experiment of thesis Ch. 8 as one typed value: what `ile run`, `ile ablate`, `ile forgetting` and the
// dataset benchmarks learn. Each field is the config key `section.key` (a [section] key of a config file and a
// --section.key flag); results.json and checkpoints record it through to_json, with its real types.
namespace ile::experiment {

// The largest seed: every seed fits 32 bits, so that each generator sees the value given.
inline constexpr double kMaxSeed = 4294967295.0;
// --seeds: the most repetitions of one experiment.
inline constexpr double kMaxRepetitions = 1000;

struct DataSpec {
  std::string source = "fashion_mnist";  // fashion_mnist, manifest, core50 or mhri
  std::filesystem::path manifest;        // data.source = manifest
  data::FashionMnistConfig fashion;      // data.dir, classes_per_batch, train_per_class, test_per_class, seed
  data::Core50Config core50;             // its `root` is also the MHRI root; `pack` and `run` are set when loading
  std::filesystem::path pack;            // images from `ile data pack` instead of files
  std::size_t test_subsample = 1;        // intermediate steps score every n-th test sample
  bool full_test_at_end = true;
  std::vector<int> runs = {0};           // the CORe50 runs to learn, one after another; load_stream loads the first
};

struct TrainSpec {
  train::FinetuneConfig finetune;  // +r of the incremental variants, and the softmax baseline's SGD
  int offline_epochs = 50;         // off+r: "the re-training is done for 50 epochs with SGD and learning rate 0.001"
  double offline_lr = 1e-3;
};

struct MemorySpec {
  std::size_t cap = 20;  // S, of the +d variants
  memory::Policy policy = memory::Policy::closest;
  memory::Metric metric = memory::Metric::euclidean;
  int k = 5;
  int n_updates = 5;
  double unknown_distance = 0;  // 0 = off
};

struct DistSpec {
  enum class Mode {
    data,  // the ranks run each experiment together (sharded describing, all-reduced gradients)
    jobs,  // each rank runs whole independent jobs alone, taking the next from a queue
  };
  dist::WorldConfig world;
  Mode mode = Mode::data;
};

struct ExperimentSpec {
  DataSpec data;
  descriptors::DescriptorConfig descriptor;  // descriptor.* and, for the CNN kinds, encoder.*
  Variant variant = Variant::parse("inc+d");  // learner.variant
  TrainSpec train;
  MemorySpec memory;
  std::uint64_t seed = 0;  // run.seed: the random policy and a CNN's random init
  int threads = 0;         // run.threads
  std::size_t checkpoint_every = 1;  // 0 = no checkpoints
  std::size_t checkpoint_keep = 2;
  std::filesystem::path output_dir = "runs/default";
  std::size_t seeds = 1;  // repetitions, the i-th with every seed moved by i
  DistSpec dist;
};

// {"data": {"source": ..., ...}, "descriptor": {...}, ...}: every key with its value, numbers as numbers. data.run
// is a number for one run, else the list.
void to_json(nlohmann::json& json, const ExperimentSpec& spec);
// The keys present in `json` (a results.json "config"), over the defaults; a value of the wrong type or out of
// its type's range throws SpecError naming it. Configs written before the typed spec read too (booleans as 0 or
// 1, dist.mode as 0 or 1).
void from_json(const nlohmann::json& json, ExperimentSpec& spec);

// Every rule of the spec, in one place: each key's own (spec_keys.h: its range, its choices, valid UTF-8 for
// texts, which results.json records), and those between keys: CORe50's runs are those of data.source = core50,
// seeds is in [1, kMaxRepetitions] and moves no seed beyond kMaxSeed. Throws SpecError naming the key.
void validate(const ExperimentSpec& spec);

// Which keys config_differences compares, as the key list's Effect says.
enum class Compared {
  results,       // what changes results (a resumed run, a finished one read back)
  beyond_seeds,  // what changes results but the seeds (runs that are repetitions of one experiment)
  between_ranks, // what ranks of one world must agree on: results and how they share the work
};

// "section.key: stored -> given" for each key of `what` whose recorded values differ (JSON as results.json and
// checkpoints record configs; an absent key is "absent", or what configs before it ran with), and for each key
// this ILE does not know.
std::vector<std::string> config_differences(const nlohmann::json& stored, const nlohmann::json& given,
                                            Compared what);

// "data.seed 3, train.seed 3, run.seed 3": the seed keys of `spec`.
std::string seed_summary(const ExperimentSpec& spec);
// "data.seed, train.seed and run.seed": the keys that --seeds moves.
std::string seed_key_names();

// The README's key table: one Markdown row per key with its default, what it accepts and what it changes.
std::string key_table_markdown();

// Each CORe50 run of data.runs times each of `seeds`, runs outer. The i-th seed (from 0) has every seed key
// moved by i.
std::vector<ExperimentSpec> repetitions(const ExperimentSpec& spec);
// "run 3 seed 5" (the parts that vary), empty for an experiment of one repetition.
std::string repetition_name(const ExperimentSpec& spec, const ExperimentSpec& one);
// Where a repetition writes below `dir`: `dir` itself for one, else dir/run-<N>/ for several data runs, then
// seed-<run.seed>/ for several seeds.
std::filesystem::path repetition_folder(const std::filesystem::path& dir, const ExperimentSpec& spec,
                                        const ExperimentSpec& one);

}  // namespace ile::experiment
