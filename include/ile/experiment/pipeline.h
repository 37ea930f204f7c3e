#pragma once
#include "ile/data/stream.h"
#include "ile/descriptors/descriptor.h"
#include "ile/eval/evaluator.h"
#include "ile/experiment/spec.h"
#include "ile/learner/learner.h"
#include "ile/train/finetuner.h"
#include "ile/train/softmax_regression.h"

#include <memory>
#include <vector>

// What an ExperimentSpec learns with, assembled: the one place where a variant becomes a learner.
namespace ile::experiment {

// The stream of data.source; mhri is a set of folds (load_folds). Throws SpecError for a missing data key.
data::Stream load_stream(const ExperimentSpec& spec);
// Leave-one-user-out folds of data.source = mhri (a <user>/<label>/ tree) or manifest (by its group column).
std::vector<data::Stream> load_folds(const ExperimentSpec& spec);
eval::TestSchedule test_schedule(const ExperimentSpec& spec);

// A learner of spec.variant on its stream. The parts live on the heap, so a Pipeline moves without moving
// what the learner refers to.
struct Pipeline {
  const data::Stream* stream = nullptr;             // as the variant learns it: the offline ones in one batch
  std::unique_ptr<data::Stream> rebatched;          // that batch, for the offline variants
  std::unique_ptr<descriptors::Descriptor> descriptor;
  std::unique_ptr<train::TwoPhaseFinetuner> updater;  // +r: finetunes the CNN descriptor after each batch
  std::unique_ptr<train::SoftmaxRegression> softmax;  // the softmax baseline's classifier, else the memory's k-NN
  memory::MemoryConfig memory;                        // the classifier of every other variant
  train::FinetuneConfig finetune;                     // what `updater` runs (off+r: its offline epochs and rate)
  std::unique_ptr<learner::Learner> learner;
};

// Assembles spec.variant: off/off+r learn `stream` as one batch with unlimited memory, +d caps it at
// memory.cap, +r finetunes (which needs a CNN descriptor: else SpecError on learner.variant), softmax trains a
// softmax regression instead of keeping clusters. The learner and the finetuner share their work over the ranks
// of `world`. `stream` and `world` must outlive the pipeline.
Pipeline build_pipeline(const ExperimentSpec& spec, const data::Stream& stream, dist::World& world);

// What a run will hold in memory at most, estimated before it learns from one described view: the descriptors
// of the memory, of the largest batch and of the test set, the stored views, and for +r the finetuning input.
struct MemoryEstimate {
  int64_t descriptor_floats = 0;  // per view
  double descriptors_bytes = 0, views_bytes = 0, finetune_bytes = 0;
  double available_bytes = 0;  // MemAvailable of /proc/meminfo when estimated
  double total_bytes() const { return descriptors_bytes + views_bytes + finetune_bytes; }
  std::string summary() const;  // "about 1.2 GB (descriptors 1.1 GB: 4,096 floats a view, ...)"
};

// Estimates `pipeline`'s run of `spec` and throws SpecError naming the keys that size it when the estimate
// exceeds the memory the machine has available.
MemoryEstimate estimate_memory(Pipeline& pipeline, const ExperimentSpec& spec);

// Parameters of the pipeline's networks in MB (thesis Table 8.4), 0 for a static descriptor and no softmax.
double network_mb(const Pipeline& pipeline);

}  // namespace ile::experiment
