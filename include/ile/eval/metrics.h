#pragma once
#include <cstddef>
#include <optional>
#include <vector>

// Continual-learning metrics computed from the predictions a run already makes: no extra forward passes.
// Definitions (README "Continual-learning metrics"): experience j is training batch j, and a test sample belongs
// to the experience that first taught its label.
namespace ile::eval {

// Correct predictions out of `total` test samples of one group (an experience, a label, the seen labels).
struct Tally {
  std::size_t correct = 0;
  std::size_t total = 0;
  std::optional<double> accuracy() const;  // empty for a group without test samples
};

// Counts of (true label, predicted label) over labels 0..labels-1, plus a last column for "unknown" answers.
class ConfusionMatrix {
 public:
  ConfusionMatrix() = default;
  explicit ConfusionMatrix(std::size_t labels) : labels_(labels), counts_(labels * (labels + 1), 0) {}
  // `predicted` < 0 is "unknown". Throws std::out_of_range for a label outside 0..labels-1.
  void add(int truth, int predicted);
  std::size_t labels() const { return labels_; }
  std::size_t count(std::size_t truth, std::size_t predicted) const {
    return counts_.at(truth * (labels_ + 1) + predicted);
  }
  std::size_t unknown(std::size_t truth) const { return count(truth, labels_); }
  // Row-major, labels x (labels + 1): what checkpoints store.
  const std::vector<std::size_t>& counts() const { return counts_; }
  static ConfusionMatrix from_counts(std::size_t labels, std::vector<std::size_t> counts);

 private:
  std::size_t labels_ = 0;
  std::vector<std::size_t> counts_;
};

// For each label 0..labels-1, the index of the first training batch that holds it (its experience), or -1 for a
// label no batch teaches. `batch_labels[b]` are the labels of batch b's samples.
std::vector<int> experience_of_labels(const std::vector<std::vector<int>>& batch_labels, std::size_t labels);

// The test-set scores of one step, after `experiences_learned` training batches.
struct StepScores {
  std::vector<Tally> per_experience;  // experiences 0..experiences_learned-1
  std::vector<Tally> per_label;       // by label; total 0 for a label absent from the test set
  Tally seen;                         // test samples whose label was taught by the batches learned so far
};

// Scores predictions (`predicted[i]` for the test sample of label `truth[i]`; < 0 is "unknown"). Adds each
// sample to `confusion` too when it is given.
StepScores score_step(const std::vector<int>& truth, const std::vector<int>& predicted,
                      const std::vector<int>& experience_of_label, std::size_t experiences_learned,
                      ConfusionMatrix* confusion = nullptr);

// R[i][j]: accuracy on experience j after learning batches 0..i (j <= i); empty where experience j has no test
// samples (a batch that teaches no new label, or one whose labels are not in the test set).
using AccuracyMatrix = std::vector<std::vector<std::optional<double>>>;
// R from the scores of steps 1..T, in order.
AccuracyMatrix accuracy_matrix(const std::vector<StepScores>& steps);

// The final figures of a run whose last row of R is R[T] (T = R.size() - 1). Each is empty when it is undefined.
struct ContinualSummary {
  // Mean of R[T][j] over the experiences with test samples.
  std::optional<double> average_accuracy;
  // Chaudhry et al. 2018: mean over experiences j < T of (max over j <= l < T of R[l][j]) - R[T][j].
  std::optional<double> forgetting;
  // Lopez-Paz & Ranzato 2017: mean over experiences j < T of R[T][j] - R[j][j].
  std::optional<double> bwt;
};
ContinualSummary summarize(const AccuracyMatrix& R);

}  // namespace ile::eval
