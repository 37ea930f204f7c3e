#include "ile/experiment/cost_model.h"

#include "ile/experiment/pipeline.h"

#include <algorithm>

namespace ile::experiment {

std::vector<StepWork> step_work(const std::vector<std::vector<int>>& batch_labels, std::size_t test_size,
                                std::size_t cap, Retraining retraining, const eval::TestSchedule& schedule,
                                std::size_t first_step) {
  std::vector<std::size_t> views_of_label;
  std::vector<StepWork> steps;
  const std::size_t subsample = std::max<std::size_t>(1, schedule.subsample);
  const std::size_t reduced = (test_size + subsample - 1) / subsample;
  for (std::size_t s = 0; s < batch_labels.size(); ++s) {
    for (const int label : batch_labels[s]) {
      const auto index = static_cast<std::size_t>(label);
      if (views_of_label.size() <= index) views_of_label.resize(index + 1, 0);
      ++views_of_label[index];
    }
    StepWork step;
    step.batch_views = batch_labels[s].size();
    // Every view becomes a cluster; a full label merges back to the cap.
    for (const std::size_t views : views_of_label) step.stored_views += cap > 0 ? std::min(cap, views) : views;
    if (retraining == Retraining::stored_views) step.train_views = step.stored_views;
    if (retraining == Retraining::batch) step.train_views = step.batch_views;
    if (retraining != Retraining::none) step.reembedded_views = step.stored_views;
    const bool last = s + 1 == batch_labels.size();
    const bool stale = s == first_step || retraining != Retraining::none;  // the test descriptors must be computed
    if (subsample == 1) {
      step.test_views = test_size;
      step.described_test_views = stale ? test_size : 0;
    } else {
      const bool whole = last && schedule.full_at_end;
      step.test_views = whole ? test_size : reduced;
      step.subsample_views = whole ? reduced : 0;
      // The subsample's descriptors are kept between steps; the whole set is described at the end only.
      step.described_test_views = (stale ? reduced : 0) + (whole ? test_size : 0);
    }
    steps.push_back(step);
  }
  return steps;
}

std::vector<StepWork> step_work(const Pipeline& p, const ExperimentSpec& spec, std::size_t first_step) {
  const data::Stream& learned = *p.stream;
  std::vector<std::vector<int>> labels;
  for (const data::Batch& batch : learned.train_batches) {
    std::vector<int>& batch_labels = labels.emplace_back();
    for (const data::Sample& sample : batch) batch_labels.push_back(sample.label);
  }
  Retraining retraining = Retraining::none;
  if (p.updater)
    retraining = spec.variant.retrains_on == learner::RetrainData::batch ? Retraining::batch : Retraining::stored_views;
  return step_work(labels, learned.test.size(), p.softmax ? 0 : p.memory.cap, retraining, test_schedule(spec),
                   first_step);
}

}  // namespace ile::experiment
