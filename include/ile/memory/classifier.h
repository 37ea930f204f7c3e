#pragma once
#include "ile/memory/metric.h"

#include <cstdint>
#include <vector>

namespace ile::memory {

// A label among a query's k nearest centroids and its share of their votes.
struct Vote {
  int label;
  float share;  // votes / k
};

struct Prediction {
  static constexpr int kUnknown = -1;
  int label;          // kUnknown when the nearest centroid is beyond unknown_distance (or nothing was learned)
  float confidence;   // votes for the label / k (the softmax baseline: its probability)
  float distance;     // to the nearest centroid (the softmax baseline: 0)
  // The cluster memory's: every label among the k nearest, most votes first (a tie: the nearest first), also
  // when the prediction is unknown; a robot shows them as its runners-up. Empty for the softmax baseline.
  std::vector<Vote> votes = {};
  bool unknown() const { return label == kUnknown; }
};

// What classifies descriptors into labels, as faiss's indexes do: labelled rows are added, queries are voted on.
// ILE's cluster memory (k-NN over each label's clusters) and the softmax baseline (train::SoftmaxRegression) are
// the two; a learner drives either the same way.
class Classifier {
 public:
  virtual ~Classifier() = default;
  // Learns the rows of `descriptors`, row i labelled labels[i] and described from view view_ids[i]. Returns the
  // views it no longer refers to, so that the caller frees them (every one, for a classifier that keeps none).
  virtual std::vector<std::uint64_t> add(const MatrixRef& descriptors, const std::vector<int>& labels,
                                         const std::vector<std::uint64_t>& view_ids) = 0;
  // The label each query row is voted, with its confidence and distance.
  virtual std::vector<Prediction> predict(const MatrixRef& queries) const = 0;
};

}  // namespace ile::memory
