#pragma once
#include "ile/data/stream.h"
#include "ile/learner/learner.h"

#include <functional>
#include <vector>

namespace ile::eval {

struct Evaluation {
  double accuracy = 0;  // correct / total; unknown predictions count as wrong
  std::size_t correct = 0;
  std::size_t total = 0;
  std::size_t unknown = 0;
  double describe_seconds = 0;  // 0 when the cached test descriptors were still valid
  double predict_seconds = 0;
};

// Scores a learner on a fixed test set, describing the test views again only when the descriptor changed.
class Evaluator {
 public:
  explicit Evaluator(const data::Batch& test) : test_(test) {}
  Evaluation evaluate(learner::Learner& learner);

 private:
  const data::Batch& test_;
  descriptors::Matrix descriptors_;
  int descriptors_version_ = -1;
};

struct StepRecord {
  int step = 0;  // training batches learned so far, from 1
  std::size_t seen_samples = 0;
  std::size_t seen_labels = 0;
  std::size_t clusters = 0;
  std::size_t stored_bytes = 0;
  learner::StepTimings train;
  Evaluation evaluation;
};

struct RunRecord {
  std::vector<StepRecord> steps;
  double seconds = 0;  // wall time of the whole run
};

// The protocol of every ILE run: for each training batch, learn it, then evaluate on the test set.
RunRecord run_stream(const data::Stream& stream, learner::Learner& learner,
                     const std::function<void(const StepRecord&)>& on_step = {});

}  // namespace ile::eval
