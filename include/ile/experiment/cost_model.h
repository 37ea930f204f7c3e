#pragma once
#include "ile/eval/evaluator.h"

#include <cstddef>
#include <vector>

namespace ile::data {
struct Stream;
}

// What each step of a run processes, derived from its stream and settings alone: the one model behind the
// progress line's ETAs (those counts times the seconds per view measured so far) and `ile bench
// project-core50` (times the per-view costs of `ile bench step`).
namespace ile::experiment {

struct Pipeline;
struct ExperimentSpec;

struct StepWork {
  std::size_t batch_views = 0;           // described and inserted at the start of the step
  std::size_t stored_views = 0;          // kept after it, each a cluster
  std::size_t train_views = 0;           // finetuned on in each epoch of both phases (+r variants), else 0
  std::size_t reembedded_views = 0;      // the stored views, re-embedded after a finetune (+r variants), else 0
  std::size_t test_views = 0;            // scored for the step's accuracy: the test set, or its subsample
  std::size_t subsample_views = 0;       // scored too on the last step of a subsampled run, for comparison
  std::size_t described_test_views = 0;  // of the test views scored, those described anew
};

// What an encoder update trains on, if anything.
enum class Retraining { none, stored_views, batch };

// Steps that learn batches whose labels are `batch_labels` (one list per batch), each label keeping at most
// `cap` views (0 = all), tested on `test_size` views as `schedule` says, starting at step `first_step` (from 0;
// the test descriptors are computed afresh there, and after every step whose encoder changed).
std::vector<StepWork> step_work(const std::vector<std::vector<int>>& batch_labels, std::size_t test_size,
                                std::size_t cap, Retraining retraining, const eval::TestSchedule& schedule,
                                std::size_t first_step);

// The steps of `pipeline` (built from `spec`) as it learns its stream.
std::vector<StepWork> step_work(const Pipeline& pipeline, const ExperimentSpec& spec, std::size_t first_step);

}  // namespace ile::experiment
