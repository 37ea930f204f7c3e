#include "ile/eval/metrics.h"

#include <gtest/gtest.h>

#include <stdexcept>
#include <vector>

using ile::eval::AccuracyMatrix;
using ile::eval::ConfusionMatrix;
using ile::eval::StepScores;

namespace {

constexpr int kUnknown = -1;

// A hand-made stream of four batches over labels 0..3. Batch 1 teaches label 0, batch 2 label 1, batch 3
// labels 2 and 0 again, batch 4 only label 0 (no new label: experience 4 has no test samples). Label 3 is in
// the test set but never taught. Label 0 is forgotten at step 2 and relearned at step 3.
const std::vector<std::vector<int>> kBatchLabels = {{0, 0}, {1}, {2, 0}, {0}};
// Test set: four samples of label 0, two of label 1, two of label 2, one of label 3.
const std::vector<int> kTruth = {0, 0, 0, 0, 1, 1, 2, 2, 3};

// The predictions of steps 1..4, chosen to give these accuracies per experience (by hand):
//   step 1: label 0 4/4                      R[0] = {1}
//   step 2: label 0 1/4, label 1 1/2         R[1] = {0.25, 0.5}
//   step 3: label 0 3/4, 1 2/2, 2 2/2        R[2] = {0.75, 1, 1}
//   step 4: label 0 2/4, 1 1/2, 2 1/2        R[3] = {0.5, 0.5, 0.5, -}
const std::vector<std::vector<int>> kPredicted = {
    {0, 0, 0, 0, 0, 0, 0, 0, 0},
    {0, 1, 1, kUnknown, 1, 0, 1, 1, 1},
    {0, 0, 0, 2, 1, 1, 2, 2, 2},
    {0, 0, 1, kUnknown, 1, 0, 2, 0, 3},
};

std::vector<StepScores> score_all(ConfusionMatrix* last_confusion) {
  const std::vector<int> experience = ile::eval::experience_of_labels(kBatchLabels, 4);
  std::vector<StepScores> steps;
  for (std::size_t s = 0; s < kPredicted.size(); ++s)
    steps.push_back(ile::eval::score_step(kTruth, kPredicted[s], experience, s + 1,
                                          s + 1 == kPredicted.size() ? last_confusion : nullptr));
  return steps;
}

}  // namespace

TEST(Metrics, ExperienceOfALabelIsTheFirstBatchThatTeachesIt) {
  EXPECT_EQ(ile::eval::experience_of_labels(kBatchLabels, 4), (std::vector<int>{0, 1, 2, -1}));
  EXPECT_THROW(ile::eval::experience_of_labels({{0, 4}}, 4), std::out_of_range);
}

TEST(Metrics, AccuracyMatrixMatchesTheHandComputedOne) {
  const AccuracyMatrix R = ile::eval::accuracy_matrix(score_all(nullptr));
  const AccuracyMatrix expected = {{1.0}, {0.25, 0.5}, {0.75, 1.0, 1.0}, {0.5, 0.5, 0.5, std::nullopt}};
  ASSERT_EQ(R.size(), expected.size());
  for (std::size_t i = 0; i < R.size(); ++i) {
    ASSERT_EQ(R[i].size(), expected[i].size()) << "step " << i + 1;
    for (std::size_t j = 0; j < R[i].size(); ++j) {
      ASSERT_EQ(R[i][j].has_value(), expected[i][j].has_value()) << "R[" << i << "][" << j << "]";
      if (R[i][j]) {
        EXPECT_DOUBLE_EQ(*R[i][j], *expected[i][j]) << "R[" << i << "][" << j << "]";
      }
    }
  }
}

TEST(Metrics, AverageAccuracyForgettingAndBwtMatchTheirDefinitions) {
  const ile::eval::ContinualSummary summary = ile::eval::summarize(ile::eval::accuracy_matrix(score_all(nullptr)));
  // Mean of the last row over experiences with samples: (0.5 + 0.5 + 0.5) / 3.
  EXPECT_DOUBLE_EQ(summary.average_accuracy.value(), 0.5);
  // Best earlier accuracy minus last: experience 1: 1 - 0.5 (the best is step 1's, before the forgetting);
  // experience 2: 1 - 0.5 (step 3's, after the relearning); experience 3: 1 - 0.5.
  EXPECT_DOUBLE_EQ(summary.forgetting.value(), 0.5);
  // Last minus the accuracy just after learning: (0.5 - 1) + (0.5 - 0.5) + (0.5 - 1), over 3.
  EXPECT_DOUBLE_EQ(summary.bwt.value(), -1.0 / 3.0);
}

TEST(Metrics, PerLabelSeenAndUnknownPredictionsAreCountedAsWrong) {
  const std::vector<StepScores> steps = score_all(nullptr);
  const StepScores& second = steps[1];
  EXPECT_EQ(second.per_label[0].correct, 1u);  // one of label 0's answers is "unknown"
  EXPECT_EQ(second.per_label[0].total, 4u);
  // Seen at step 2: labels 0 and 1 (2 of 6 right); label 2 and the never-taught label 3 are not seen yet.
  EXPECT_EQ(second.seen.correct, 2u);
  EXPECT_EQ(second.seen.total, 6u);
  // The never-taught label is scored per label but belongs to no experience.
  const StepScores& last = steps[3];
  EXPECT_EQ(last.per_label[3].correct, 1u);
  EXPECT_EQ(last.per_label[3].total, 1u);
  EXPECT_EQ(last.seen.total, 8u);
  EXPECT_FALSE(last.per_experience[3].accuracy().has_value());
}

TEST(Metrics, ConfusionCountsEveryPairAndUnknownAnswers) {
  ConfusionMatrix confusion(4);
  score_all(&confusion);
  // Step 4: label 0 -> {0, 0, 1, unknown}; label 1 -> {1, 0}; label 2 -> {2, 0}; label 3 -> {3}.
  EXPECT_EQ(confusion.count(0, 0), 2u);
  EXPECT_EQ(confusion.count(0, 1), 1u);
  EXPECT_EQ(confusion.unknown(0), 1u);
  EXPECT_EQ(confusion.count(1, 0), 1u);
  EXPECT_EQ(confusion.count(1, 1), 1u);
  EXPECT_EQ(confusion.count(2, 0), 1u);
  EXPECT_EQ(confusion.count(2, 2), 1u);
  EXPECT_EQ(confusion.count(3, 3), 1u);
  std::size_t sum = 0;
  for (std::size_t c : confusion.counts()) sum += c;
  EXPECT_EQ(sum, kTruth.size());
  EXPECT_EQ(ConfusionMatrix::from_counts(4, confusion.counts()).counts(), confusion.counts());
  EXPECT_THROW(ConfusionMatrix::from_counts(4, {1, 2}), std::invalid_argument);
  EXPECT_THROW(confusion.add(0, 4), std::out_of_range);
}

TEST(Metrics, OneStepHasNoForgettingAndNoTransfer) {
  const ile::eval::ContinualSummary summary = ile::eval::summarize({{0.8}});
  EXPECT_DOUBLE_EQ(summary.average_accuracy.value(), 0.8);
  EXPECT_FALSE(summary.forgetting.has_value());
  EXPECT_FALSE(summary.bwt.has_value());
  EXPECT_FALSE(ile::eval::summarize({}).average_accuracy.has_value());
}
