#pragma once
#include "ile/memory/classifier.h"
#include "ile/memory/metric.h"

#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <unordered_map>
#include <vector>

namespace ile::memory {

// How a label that holds cap + 1 clusters is shrunk back to cap (thesis Alg. 1 and Ch. 8).
enum class Policy {
  closest,      // merge the closest pair: the higher score is kept (ties: earlier inserted), score + 1
  combination,  // Alg. 1: merge closest + penalise the farthest, every n_updates-th full insert remove the worst
  random,       // drop a uniformly random cluster of the label (seeded)
};

Policy parse_policy(const std::string& name);  // throws std::invalid_argument listing the valid names
std::string policy_name(Policy policy);
const std::vector<std::string>& policy_names();

struct MemoryConfig {
  std::size_t cap = 0;  // clusters per label; 0 = unlimited
  Policy policy = Policy::closest;
  Metric metric = Metric::euclidean;
  int k = 5;
  int n_updates = 5;  // combination: every n_updates-th full insert removes the worst-scored cluster
  std::optional<float> unknown_distance;  // predictions farther than this from every centroid are unknown
  std::uint64_t seed = 0;                 // random policy
};

struct Cluster {
  int label;
  int score;
  std::uint64_t view_id;  // the stored view the centroid came from
  std::uint64_t order;    // insertion counter, unique and increasing
};

// Everything a memory needs to continue exactly where it was: written into checkpoints and bundles.
struct MemoryState {
  Matrix centroids;  // row i belongs to clusters[i]
  std::vector<Cluster> clusters;
  std::uint64_t next_order = 0;
  std::uint64_t full_inserts = 0;
  std::string random_state;  // the random policy's generator, as std::mt19937_64 prints itself
};

// The class models of the thesis: every label owns a set of clusters (centroid, score, view), at most `cap`
// of them; queries are classified by the mode of their k nearest centroids. Depends on Eigen only.
class ClusterMemory : public Classifier {
 public:
  explicit ClusterMemory(MemoryConfig config);

  // insert() of each row in turn; the dropped views of all of them.
  std::vector<std::uint64_t> add(const MatrixRef& descriptors, const std::vector<int>& labels,
                                 const std::vector<std::uint64_t>& view_ids) override;

  // Adds a cluster with centroid `descriptor`; when its label then holds cap + 1 clusters the policy shrinks
  // it back. Returns the view ids of dropped clusters (possibly the new one's), so the caller frees them.
  std::vector<std::uint64_t> insert(const Eigen::Ref<const Eigen::RowVectorXf>& descriptor, int label,
                                    std::uint64_t view_id);

  // k nearest centroids over all labels; label = their mode, a tie between labels goes to the tied label that
  // owns the nearest of the k. Queries are rows.
  std::vector<Prediction> predict(const MatrixRef& queries) const override;

  // Replaces every centroid, e.g. after the encoder changed and stored views were re-embedded; row i belongs
  // to cluster i. The dimension may change.
  void set_centroids(Matrix centroids);

  std::size_t size() const { return clusters_.size(); }
  std::size_t dimension() const { return static_cast<std::size_t>(storage_.cols()); }
  const std::vector<Cluster>& clusters() const { return clusters_; }
  // Row i is the centroid of clusters()[i].
  Eigen::Map<const Matrix> centroids() const;
  std::vector<int> labels() const;  // sorted
  std::size_t clusters_of(int label) const;
  std::uint64_t full_inserts() const { return full_inserts_; }
  const MemoryConfig& config() const { return config_; }

  MemoryState state() const;
  // Replaces the contents with `state` (from state() of a memory with the same config); throws
  // std::invalid_argument if it is inconsistent: sizes, duplicate or out-of-order counters, a full label.
  void restore(MemoryState state);

  // Throws std::logic_error if a label holds more than cap clusters or the bookkeeping disagrees.
  void check_invariants() const;

 private:
  std::vector<std::size_t> rows_of(int label) const;
  std::uint64_t shrink(int label);  // returns the dropped view id
  std::uint64_t merge_closest(const std::vector<std::size_t>& rows, const Matrix& distances);
  void remove_row(std::size_t row);

  MemoryConfig config_;
  Matrix storage_;  // rows [0, size()) are the centroids; spare rows let inserts append in amortised O(d)
  std::vector<Cluster> clusters_;
  std::unordered_map<int, std::size_t> label_counts_;
  std::uint64_t next_order_ = 0;
  std::uint64_t full_inserts_ = 0;
  std::mt19937_64 random_;
};

}  // namespace ile::memory
