#include "ile/eval/metrics.h"

#include <algorithm>
#include <stdexcept>
#include <string>

namespace ile::eval {

std::optional<double> Tally::accuracy() const {
  if (total == 0) return std::nullopt;
  return double(correct) / double(total);
}

void ConfusionMatrix::add(int truth, int predicted) {
  const auto in_range = [&](int label) { return label >= 0 && static_cast<std::size_t>(label) < labels_; };
  if (!in_range(truth) || (predicted >= 0 && !in_range(predicted)))
    throw std::out_of_range("confusion matrix of " + std::to_string(labels_) + " labels: label " +
                            std::to_string(in_range(truth) ? predicted : truth) + " is out of range");
  const std::size_t column = predicted < 0 ? labels_ : static_cast<std::size_t>(predicted);
  ++counts_[static_cast<std::size_t>(truth) * (labels_ + 1) + column];
}

ConfusionMatrix ConfusionMatrix::from_counts(std::size_t labels, std::vector<std::size_t> counts) {
  if (labels > (std::size_t{1} << 20) || counts.size() != labels * (labels + 1))
    throw std::invalid_argument("confusion matrix of " + std::to_string(labels) + " labels needs " +
                                std::to_string(labels * (labels + 1)) + " counts, not " +
                                std::to_string(counts.size()));
  ConfusionMatrix matrix(labels);
  matrix.counts_ = std::move(counts);
  return matrix;
}

std::vector<int> experience_of_labels(const std::vector<std::vector<int>>& batch_labels, std::size_t labels) {
  std::vector<int> experience(labels, -1);
  for (std::size_t b = 0; b < batch_labels.size(); ++b)
    for (int label : batch_labels[b]) {
      if (label < 0 || static_cast<std::size_t>(label) >= labels)
        throw std::out_of_range("training batch " + std::to_string(b + 1) + " holds label " + std::to_string(label) +
                                ", outside 0.." + std::to_string(labels - 1));
      int& first = experience[static_cast<std::size_t>(label)];
      if (first < 0) first = static_cast<int>(b);
    }
  return experience;
}

StepScores score_step(const std::vector<int>& truth, const std::vector<int>& predicted,
                      const std::vector<int>& experience_of_label, std::size_t experiences_learned,
                      ConfusionMatrix* confusion) {
  if (truth.size() != predicted.size())
    throw std::invalid_argument(std::to_string(predicted.size()) + " predictions for " +
                                std::to_string(truth.size()) + " test samples");
  StepScores scores;
  scores.per_experience.resize(experiences_learned);
  scores.per_label.resize(experience_of_label.size());
  for (std::size_t i = 0; i < truth.size(); ++i) {
    if (truth[i] < 0 || static_cast<std::size_t>(truth[i]) >= experience_of_label.size())
      throw std::out_of_range("test sample " + std::to_string(i) + " has label " + std::to_string(truth[i]) +
                              ", outside 0.." + std::to_string(experience_of_label.size() - 1));
    const bool correct = predicted[i] == truth[i];
    Tally& label = scores.per_label[static_cast<std::size_t>(truth[i])];
    label.total += 1;
    label.correct += correct;
    const int experience = experience_of_label[static_cast<std::size_t>(truth[i])];
    if (experience >= 0 && static_cast<std::size_t>(experience) < experiences_learned) {
      Tally& tally = scores.per_experience[static_cast<std::size_t>(experience)];
      tally.total += 1;
      tally.correct += correct;
      scores.seen.total += 1;
      scores.seen.correct += correct;
    }
    if (confusion) confusion->add(truth[i], predicted[i]);
  }
  return scores;
}

AccuracyMatrix accuracy_matrix(const std::vector<StepScores>& steps) {
  AccuracyMatrix R;
  for (const StepScores& step : steps) {
    std::vector<std::optional<double>>& row = R.emplace_back();
    for (const Tally& tally : step.per_experience) row.push_back(tally.accuracy());
  }
  return R;
}

ContinualSummary summarize(const AccuracyMatrix& R) {
  ContinualSummary summary;
  if (R.empty()) return summary;
  const std::size_t T = R.size() - 1;
  const std::vector<std::optional<double>>& last = R[T];
  double accuracy_sum = 0, forgetting_sum = 0, transfer_sum = 0;
  std::size_t scored = 0, earlier = 0;
  for (std::size_t j = 0; j < last.size(); ++j) {
    if (!last[j]) continue;
    accuracy_sum += *last[j];
    ++scored;
    if (j == T) continue;
    double best = 0;
    for (std::size_t l = j; l < T; ++l)
      if (j < R[l].size() && R[l][j]) best = std::max(best, *R[l][j]);
    forgetting_sum += best - *last[j];
    // R[j][j] exists: an experience with test samples is scored from the step that teaches it on.
    transfer_sum += *last[j] - R[j][j].value_or(0.0);
    ++earlier;
  }
  if (scored) summary.average_accuracy = accuracy_sum / double(scored);
  if (earlier) {
    summary.forgetting = forgetting_sum / double(earlier);
    summary.bwt = transfer_sum / double(earlier);
  }
  return summary;
}

}  // namespace ile::eval
