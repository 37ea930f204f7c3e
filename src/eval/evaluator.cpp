#include "ile/eval/evaluator.h"

#include "ile/data/clock.h"

#include <algorithm>
#include <chrono>
#include <set>
#include <stdexcept>
#include <string>

namespace ile::eval {

std::size_t label_count(const data::Stream& stream) {
  int largest = -1;
  for (const data::Batch& batch : stream.train_batches)
    for (const data::Sample& sample : batch) largest = std::max(largest, sample.label);
  for (const data::Sample& sample : stream.test) largest = std::max(largest, sample.label);
  return std::max(stream.label_names.size(), static_cast<std::size_t>(largest + 1));
}

std::vector<int> label_experiences(const data::Stream& stream) {
  std::vector<std::vector<int>> batch_labels;
  for (const data::Batch& batch : stream.train_batches) {
    std::vector<int>& labels = batch_labels.emplace_back();
    for (const data::Sample& sample : batch) labels.push_back(sample.label);
  }
  return experience_of_labels(batch_labels, label_count(stream));
}

Evaluation Evaluator::evaluate(learner::Learner& learner, std::size_t experiences_learned, ConfusionMatrix* confusion) {
  Evaluation evaluation;
  evaluation.total = test_.size();
  if (descriptors_version_ != learner.descriptor().version() || descriptors_.rows() == 0) {
    const auto start = std::chrono::steady_clock::now();
    descriptors_ = learner::describe_all(learner.world(), learner.descriptor(), test_.size(),
                                         [&](std::size_t i) { return data::load_image(test_[i]); }, progress_);
    descriptors_version_ = learner.descriptor().version();
    evaluation.describe_seconds = seconds_since(start);
  }
  const auto start = std::chrono::steady_clock::now();
  if (!test_.empty())
    learner::require_memory_width(learner.memory(), descriptors_,
                                  "the test views (the first: " + learner::origin_of(test_[0]) + ")");
  const std::vector<memory::Prediction> predictions = learner.predict(descriptors_);
  evaluation.predict_seconds = seconds_since(start);
  std::vector<int> truth(test_.size()), predicted(test_.size());
  for (std::size_t i = 0; i < predictions.size(); ++i) {
    evaluation.unknown += predictions[i].unknown();
    evaluation.correct += predictions[i].label == test_[i].label;
    truth[i] = test_[i].label;
    predicted[i] = predictions[i].label;
  }
  evaluation.scores = score_step(truth, predicted, experience_of_label_, experiences_learned, confusion);
  evaluation.accuracy = test_.empty() ? 0.0 : double(evaluation.correct) / double(test_.size());
  return evaluation;
}

RunRecord run_stream(const data::Stream& stream, learner::Learner& learner,
                     const std::function<void(const StepRecord&, const RunRecord&)>& on_step, TestSchedule schedule,
                     RunRecord resumed, const data::Progress& test_progress) {
  const auto start = std::chrono::steady_clock::now();
  RunRecord record = std::move(resumed);
  const double seconds_before = record.seconds;
  if (record.steps.size() > stream.train_batches.size())
    throw std::invalid_argument("resumed after " + std::to_string(record.steps.size()) + " batches of a stream of " +
                                std::to_string(stream.train_batches.size()));
  const std::size_t subsample = std::max<std::size_t>(1, schedule.subsample);
  data::Batch reduced_test;
  for (std::size_t i = 0; i < stream.test.size(); i += subsample) reduced_test.push_back(stream.test[i]);
  const std::vector<int> experiences = label_experiences(stream);
  Evaluator evaluator(stream.test, experiences);
  Evaluator reduced_evaluator(reduced_test, experiences);
  evaluator.set_progress(test_progress);
  reduced_evaluator.set_progress(test_progress);
  const std::size_t labels = experiences.size();
  record.experience_of_label = experiences;
  record.label_names = stream.label_names;
  record.label_names.resize(labels);
  for (std::size_t label = 0; label < labels; ++label)
    if (record.label_names[label].empty()) record.label_names[label] = "label " + std::to_string(label);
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
    const std::string at_step =
        "step " + std::to_string(step.step) + " of " + std::to_string(stream.train_batches.size()) + ": ";
    try {
      step.train = learner.learn(batch);
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(at_step + e.what());
    } catch (const std::runtime_error& e) {
      throw std::runtime_error(at_step + e.what());
    }
    for (const data::Sample& sample : batch) seen_labels.insert(sample.label);
    seen_samples += batch.size();
    step.seen_samples = seen_samples;
    step.seen_labels = seen_labels.size();
    step.clusters = learner.memory().size();
    step.stored_bytes = learner.stored_bytes();
    const bool last = b + 1 == stream.train_batches.size();
    const std::size_t learned = b + 1;
    ConfusionMatrix confusion(labels);
    if (subsample == 1) {
      step.evaluation = evaluator.evaluate(learner, learned, &confusion);
    } else if (last && schedule.full_at_end) {
      step.evaluation = evaluator.evaluate(learner, learned, &confusion);
      step.subsampled = reduced_evaluator.evaluate(learner, learned);
    } else {
      step.evaluation = reduced_evaluator.evaluate(learner, learned, &confusion);
      step.test_subsample = subsample;
    }
    record.confusion = std::move(confusion);
    record.steps.push_back(step);
    record.seconds = seconds_before + seconds_since(start);
    if (on_step) on_step(step, record);
  }
  record.seconds = seconds_before + seconds_since(start);
  return record;
}

AccuracyMatrix accuracy_matrix(const RunRecord& record) {
  std::vector<StepScores> steps;
  for (const StepRecord& step : record.steps)
    steps.push_back(step.subsampled ? step.subsampled->scores : step.evaluation.scores);
  return accuracy_matrix(steps);
}

}  // namespace ile::eval
