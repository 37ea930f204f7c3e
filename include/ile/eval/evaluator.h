#pragma once
#include "ile/data/stream.h"
#include "ile/eval/metrics.h"
#include "ile/learner/learner.h"

#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace ile::eval {

struct Evaluation {
  double accuracy = 0;  // correct / total; unknown predictions count as wrong
  std::size_t correct = 0;
  std::size_t total = 0;
  std::size_t unknown = 0;
  double describe_seconds = 0;  // 0 when the cached test descriptors were still valid
  double predict_seconds = 0;
  StepScores scores;  // per experience, per label and on the labels seen, from the same predictions
};

// How many labels a stream has: its names, or one more than the largest label of a sample.
std::size_t label_count(const data::Stream& stream);
// The experience (first training batch) of every label of the stream, -1 for a label no batch teaches.
std::vector<int> label_experiences(const data::Stream& stream);

// Scores a learner on a fixed test set, describing the test views again only when the descriptor changed.
class Evaluator {
 public:
  // `experience_of_label` (label_experiences) covers every label of `test`.
  Evaluator(const data::Batch& test, std::vector<int> experience_of_label)
      : test_(test), experience_of_label_(std::move(experience_of_label)) {}
  // After `experiences_learned` training batches; each answer is added to `confusion` too when it is given.
  Evaluation evaluate(learner::Learner& learner, std::size_t experiences_learned,
                      ConfusionMatrix* confusion = nullptr);
  // Hears the test views described, when the descriptor changed since the last evaluation.
  void set_progress(data::Progress progress) { progress_ = std::move(progress); }

 private:
  const data::Batch& test_;
  std::vector<int> experience_of_label_;
  descriptors::Matrix descriptors_;
  int descriptors_version_ = -1;
  data::Progress progress_;
};

// Which test samples a step scores: every `subsample`-th one (CORe50's official reduced test set takes every
// 20th line) at intermediate steps, and all of them at the last step when `full_at_end`.
struct TestSchedule {
  std::size_t subsample = 1;
  bool full_at_end = true;
};

struct StepRecord {
  int step = 0;  // training batches learned so far, from 1
  std::size_t seen_samples = 0;
  std::size_t seen_labels = 0;
  std::size_t clusters = 0;
  std::size_t stored_bytes = 0;
  learner::StepTimings train;
  Evaluation evaluation;           // on the whole test set, or on every test_subsample-th sample
  std::size_t test_subsample = 1;  // 1: `evaluation` is on the whole test set
  std::optional<Evaluation> subsampled;  // at a whole-set step of a subsampled run: the reduced set's score too
};

struct RunRecord {
  std::vector<StepRecord> steps;
  double seconds = 0;  // wall time of the whole run
  // Of the latest step's `evaluation` (kept for that step only: it is labels x labels).
  ConfusionMatrix confusion;
  std::vector<std::string> label_names;  // of labels 0..label_count-1 ("label N" where the stream has no name)
  std::vector<int> experience_of_label;  // label_experiences of the stream
};

// R (metrics.h) of a run: per step, the accuracy per experience on the test set that every step scored alike
// (the reduced one of a subsampled run, also at its whole-set last step).
AccuracyMatrix accuracy_matrix(const RunRecord& record);

// The protocol of every ILE run: for each training batch, learn it, then evaluate on the test set.
// `on_step` hears each step with the record so far. A run resumed from a checkpoint passes the record it
// had reached (`resumed`): learning continues after its last step and its steps and seconds carry over.
// `test_progress` hears the test views described.
RunRecord run_stream(const data::Stream& stream, learner::Learner& learner,
                     const std::function<void(const StepRecord&, const RunRecord&)>& on_step = {},
                     TestSchedule schedule = {}, RunRecord resumed = {}, const data::Progress& test_progress = {});

}  // namespace ile::eval
