#include "ile/eval/evaluator.h"

#include <algorithm>
#include <chrono>
#include <set>
#include <stdexcept>
#include <string>

namespace ile::eval {

namespace {

double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

Evaluation Evaluator::evaluate(learner::Learner& learner) {
  Evaluation evaluation;
  evaluation.total = test_.size();
  if (descriptors_version_ != learner.descriptor().version() || descriptors_.rows() == 0) {
    const auto start = std::chrono::steady_clock::now();
    descriptors_ = learner::describe_all(learner.descriptor(), test_.size(),
                                         [&](std::size_t i) { return data::load_image(test_[i]); });
    descriptors_version_ = learner.descriptor().version();
    evaluation.describe_seconds = seconds_since(start);
  }
  const auto start = std::chrono::steady_clock::now();
  const std::vector<memory::Prediction> predictions = learner.predict(descriptors_);
  evaluation.predict_seconds = seconds_since(start);
  for (std::size_t i = 0; i < predictions.size(); ++i) {
    evaluation.unknown += predictions[i].unknown();
    evaluation.correct += predictions[i].label == test_[i].label;
  }
  evaluation.accuracy = test_.empty() ? 0.0 : double(evaluation.correct) / double(test_.size());
  return evaluation;
}

RunRecord run_stream(const data::Stream& stream, learner::Learner& learner,
                     const std::function<void(const StepRecord&, const RunRecord&)>& on_step, TestSchedule schedule,
                     RunRecord resumed) {
  const auto start = std::chrono::steady_clock::now();
  RunRecord record = std::move(resumed);
  const double seconds_before = record.seconds;
  if (record.steps.size() > stream.train_batches.size())
    throw std::invalid_argument("resumed after " + std::to_string(record.steps.size()) + " batches of a stream of " +
                                std::to_string(stream.train_batches.size()));
  const std::size_t subsample = std::max<std::size_t>(1, schedule.subsample);
  data::Batch reduced_test;
  for (std::size_t i = 0; i < stream.test.size(); i += subsample) reduced_test.push_back(stream.test[i]);
  Evaluator evaluator(stream.test);
  Evaluator reduced_evaluator(reduced_test);
  std::set<int> seen_labels;
  std::size_t seen_samples = 0;
  for (std::size_t b = 0; b < record.steps.size(); ++b) {
    for (const data::Sample& sample : stream.train_batches[b]) seen_labels.insert(sample.label);
    seen_samples += stream.train_batches[b].size();
  }
  for (std::size_t b = record.steps.size(); b < stream.train_batches.size(); ++b) {
    const data::Batch& batch = stream.train_batches[b];
    StepRecord step;
    step.step = static_cast<int>(b) + 1;
    step.train = learner.learn(batch);
    for (const data::Sample& sample : batch) seen_labels.insert(sample.label);
    seen_samples += batch.size();
    step.seen_samples = seen_samples;
    step.seen_labels = seen_labels.size();
    step.clusters = learner.memory().size();
    step.stored_bytes = learner.stored_bytes();
    const bool last = b + 1 == stream.train_batches.size();
    if (subsample == 1) {
      step.evaluation = evaluator.evaluate(learner);
    } else if (last && schedule.full_at_end) {
      step.evaluation = evaluator.evaluate(learner);
      step.subsampled = reduced_evaluator.evaluate(learner);
    } else {
      step.evaluation = reduced_evaluator.evaluate(learner);
      step.test_subsample = subsample;
    }
    record.steps.push_back(step);
    record.seconds = seconds_before + seconds_since(start);
    if (on_step) on_step(step, record);
  }
  record.seconds = seconds_before + seconds_since(start);
  return record;
}

}  // namespace ile::eval
