#include "ile/memory/cluster_memory.h"

#include <algorithm>
#include <array>
#include <limits>
#include <sstream>
#include <stdexcept>

namespace ile::memory {

const std::vector<std::string>& policy_names() {
  static const std::vector<std::string> names = {"closest", "combination", "random"};
  return names;
}

Policy parse_policy(const std::string& name) {
  if (name == "closest") return Policy::closest;
  if (name == "combination") return Policy::combination;
  if (name == "random") return Policy::random;
  throw std::invalid_argument("unknown memory policy '" + name + "' (valid: closest, combination, random)");
}

std::string policy_name(Policy policy) { return policy_names().at(static_cast<std::size_t>(policy)); }

MemoryState ClusterMemory::state() const {
  std::ostringstream random;
  random << random_;
  return {Matrix(centroids()), clusters_, next_order_, full_inserts_, random.str()};
}

void ClusterMemory::restore(MemoryState state) {
  if (static_cast<std::size_t>(state.centroids.rows()) != state.clusters.size())
    throw std::invalid_argument("memory state: " + std::to_string(state.centroids.rows()) + " centroids for " +
                                std::to_string(state.clusters.size()) + " clusters");
  std::unordered_map<int, std::size_t> counts;
  for (const Cluster& cluster : state.clusters) {
    if (cluster.order >= state.next_order)
      throw std::invalid_argument("memory state: a cluster's insertion counter is not below the next one");
    if (config_.cap > 0 && ++counts[cluster.label] > config_.cap)
      throw std::invalid_argument("memory state: label " + std::to_string(cluster.label) + " holds more than cap " +
                                  std::to_string(config_.cap) + " clusters");
  }
  std::istringstream random(state.random_state);
  std::mt19937_64 generator;
  if (!(random >> generator)) throw std::invalid_argument("memory state: unreadable random generator state");
  storage_ = std::move(state.centroids);
  clusters_ = std::move(state.clusters);
  next_order_ = state.next_order;
  full_inserts_ = state.full_inserts;
  random_ = generator;
  label_counts_.clear();
  for (const Cluster& cluster : clusters_) ++label_counts_[cluster.label];
  check_invariants();
}

ClusterMemory::ClusterMemory(MemoryConfig config) : config_(config), random_(config.seed) {
  if (config_.k < 1) throw std::invalid_argument("memory.k must be at least 1");
  if (config_.n_updates < 1) throw std::invalid_argument("memory.n_updates must be at least 1");
  if (config_.cap == 1 && config_.policy != Policy::random)
    throw std::invalid_argument("memory.cap = 1 leaves no pair to merge: use cap >= 2 or policy random");
}

Eigen::Map<const Matrix> ClusterMemory::centroids() const {
  return {storage_.data(), static_cast<Eigen::Index>(clusters_.size()), storage_.cols()};
}

std::vector<std::uint64_t> ClusterMemory::add(const MatrixRef& descriptors, const std::vector<int>& labels,
                                              const std::vector<std::uint64_t>& view_ids) {
  if (labels.size() != static_cast<std::size_t>(descriptors.rows()) || view_ids.size() != labels.size())
    throw std::invalid_argument("memory add: " + std::to_string(descriptors.rows()) + " rows, " +
                                std::to_string(labels.size()) + " labels and " + std::to_string(view_ids.size()) +
                                " views");
  std::vector<std::uint64_t> dropped;
  for (std::size_t i = 0; i < labels.size(); ++i)
    for (const std::uint64_t view : insert(descriptors.row(static_cast<Eigen::Index>(i)), labels[i], view_ids[i]))
      dropped.push_back(view);
  return dropped;
}

std::vector<std::uint64_t> ClusterMemory::insert(const Eigen::Ref<const Eigen::RowVectorXf>& descriptor,
                                                 int label, std::uint64_t view_id) {
  if (clusters_.empty() && storage_.rows() == 0) storage_.resize(64, descriptor.size());
  if (descriptor.size() != storage_.cols())
    throw std::invalid_argument("descriptor of dimension " + std::to_string(descriptor.size()) +
                                " inserted into a memory of dimension " + std::to_string(storage_.cols()));
  if (!descriptor.allFinite()) throw std::invalid_argument("descriptor has NaN or infinite values");
  if (static_cast<Eigen::Index>(clusters_.size()) == storage_.rows())
    storage_.conservativeResize(2 * storage_.rows(), Eigen::NoChange);
  storage_.row(static_cast<Eigen::Index>(clusters_.size())) = descriptor;
  clusters_.push_back({label, 0, view_id, next_order_++});
  const std::size_t count = ++label_counts_[label];
  if (config_.cap == 0 || count <= config_.cap) return {};
  return {shrink(label)};
}

std::vector<std::size_t> ClusterMemory::rows_of(int label) const {
  std::vector<std::size_t> rows;
  for (std::size_t i = 0; i < clusters_.size(); ++i)
    if (clusters_[i].label == label) rows.push_back(i);
  // Insertion order makes every tie rule ("the earlier inserted") a first-found rule.
  std::sort(rows.begin(), rows.end(),
            [&](std::size_t a, std::size_t b) { return clusters_[a].order < clusters_[b].order; });
  return rows;
}

std::uint64_t ClusterMemory::shrink(int label) {
  ++full_inserts_;
  const std::vector<std::size_t> rows = rows_of(label);
  if (config_.policy == Policy::random) {
    std::uniform_int_distribution<std::size_t> pick(0, rows.size() - 1);
    const std::size_t row = rows[pick(random_)];
    const std::uint64_t dropped = clusters_[row].view_id;
    remove_row(row);
    return dropped;
  }

  if (config_.policy == Policy::combination && full_inserts_ % config_.n_updates == 0) {
    std::size_t worst = rows.front();
    for (std::size_t row : rows)
      if (clusters_[row].score < clusters_[worst].score) worst = row;
    const std::uint64_t dropped = clusters_[worst].view_id;
    remove_row(worst);
    return dropped;
  }

  Matrix label_centroids(rows.size(), storage_.cols());
  for (std::size_t i = 0; i < rows.size(); ++i) label_centroids.row(i) = storage_.row(rows[i]);
  const Matrix distances = pairwise_distances(label_centroids, label_centroids, config_.metric);
  if (config_.policy == Policy::closest) return merge_closest(rows, distances);

  // Combination: the earlier-inserted cluster of the farthest pair loses a point, unless the merge drops it.
  std::size_t far_a = 0, far_b = 1;
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (std::size_t j = i + 1; j < rows.size(); ++j)
      if (distances(i, j) > distances(far_a, far_b)) far_a = i, far_b = j;
  const std::uint64_t penalised_order = clusters_[rows[far_a]].order;
  const std::uint64_t dropped = merge_closest(rows, distances);
  for (Cluster& cluster : clusters_)
    if (cluster.order == penalised_order) --cluster.score;
  return dropped;
}

std::uint64_t ClusterMemory::merge_closest(const std::vector<std::size_t>& rows, const Matrix& distances) {
  std::size_t a = 0, b = 1;
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (std::size_t j = i + 1; j < rows.size(); ++j)
      if (distances(i, j) < distances(a, b)) a = i, b = j;
  // rows are in insertion order, so on equal scores `a` (the earlier) is kept.
  const bool keep_a = clusters_[rows[a]].score >= clusters_[rows[b]].score;
  const std::size_t kept = keep_a ? rows[a] : rows[b];
  const std::size_t dropped = keep_a ? rows[b] : rows[a];
  ++clusters_[kept].score;
  const std::uint64_t dropped_view = clusters_[dropped].view_id;
  remove_row(dropped);
  return dropped_view;
}

void ClusterMemory::remove_row(std::size_t row) {
  --label_counts_[clusters_[row].label];
  const std::size_t last = clusters_.size() - 1;
  if (row != last) {
    storage_.row(static_cast<Eigen::Index>(row)) = storage_.row(static_cast<Eigen::Index>(last));
    clusters_[row] = clusters_[last];
  }
  clusters_.pop_back();
}

namespace {

struct Neighbour {
  float key;
  std::uint64_t order;
  std::size_t cluster;
  bool operator<(const Neighbour& other) const {
    return key < other.key || (key == other.key && order < other.order);
  }
};

constexpr std::size_t kKeyChunk = 64;

// Queries per GEMM block: about 4 M keys (16 MB), small enough to be reused without page faults and large
// enough for BLAS to run at full speed.
Eigen::Index query_block_rows(std::size_t centroids) {
  const std::size_t target = (std::size_t{1} << 22) / std::max<std::size_t>(centroids, 1);
  return static_cast<Eigen::Index>(std::clamp<std::size_t>(target, 32, 4096));
}

}  // namespace

std::vector<Prediction> ClusterMemory::predict(const MatrixRef& queries) const {
  std::vector<Prediction> predictions(static_cast<std::size_t>(queries.rows()),
                                      {Prediction::kUnknown, 0.0f, std::numeric_limits<float>::infinity()});
  if (clusters_.empty()) return predictions;
  if (queries.cols() != storage_.cols())
    throw std::invalid_argument("queries of dimension " + std::to_string(queries.cols()) +
                                " for a memory of dimension " + std::to_string(storage_.cols()));
  const std::size_t k = std::min<std::size_t>(config_.k, clusters_.size());
  const Eigen::Map<const Matrix> all = centroids();
  const PreparedRows prepared = prepare_rows(all, config_.metric);
  const MatrixRef targets = transformed_rows(all, prepared);
  const float* offset = prepared.offset.data();
  const float* scale = prepared.scale.data();
  const Eigen::Index block = query_block_rows(clusters_.size());
  Matrix products(std::min(block, queries.rows()), static_cast<Eigen::Index>(clusters_.size()));
  for (Eigen::Index start = 0; start < queries.rows(); start += block) {
    const Eigen::Index rows = std::min(block, queries.rows() - start);
    const PreparedRows prepared_queries = prepare_rows(queries.middleRows(start, rows), config_.metric);
    products.topRows(rows).noalias() =
        transformed_rows(queries.middleRows(start, rows), prepared_queries) * targets.transpose();
#pragma omp parallel for schedule(static)
    for (Eigen::Index q = 0; q < rows; ++q) {
      // A sorted k-array: k is tiny, so inserting into it beats a heap or partial_sort over all centroids.
      std::vector<Neighbour> nearest;
      nearest.reserve(k + 1);
      const float* product = products.row(q).data();
      std::array<float, kKeyChunk> keys;
      for (std::size_t first = 0; first < clusters_.size(); first += kKeyChunk) {
        const std::size_t count = std::min(kKeyChunk, clusters_.size() - first);
        float smallest = std::numeric_limits<float>::infinity();
        for (std::size_t i = 0; i < count; ++i) {  // vectorised: keys of a whole chunk, then one test
          keys[i] = offset[first + i] + scale[first + i] * product[first + i];
          smallest = std::min(smallest, keys[i]);
        }
        if (nearest.size() == k && smallest > nearest.back().key) continue;
        for (std::size_t i = 0; i < count; ++i) {
          const Neighbour candidate{keys[i], clusters_[first + i].order, first + i};
          if (nearest.size() == k && !(candidate < nearest.back())) continue;
          if (nearest.size() == k) nearest.pop_back();
          nearest.insert(std::upper_bound(nearest.begin(), nearest.end(), candidate), candidate);
        }
      }
      // Mode of the k labels; a tie goes to the label met first, i.e. the one owning the nearest.
      Prediction& prediction = predictions[static_cast<std::size_t>(start + q)];
      int best_label = Prediction::kUnknown;
      std::size_t best_votes = 0;
      for (std::size_t rank = 0; rank < nearest.size(); ++rank) {
        const int label = clusters_[nearest[rank].cluster].label;
        bool counted = false;
        for (const Vote& vote : prediction.votes) counted = counted || vote.label == label;
        if (counted) continue;
        std::size_t votes = 0;
        for (const Neighbour& n : nearest) votes += clusters_[n.cluster].label == label;
        prediction.votes.push_back({label, static_cast<float>(votes) / static_cast<float>(k)});
        if (votes > best_votes) best_label = label, best_votes = votes;
      }
      // Stable: labels of equal votes stay in the order of their nearest centroid.
      std::stable_sort(prediction.votes.begin(), prediction.votes.end(),
                       [](const Vote& a, const Vote& b) { return a.share > b.share; });
      prediction.label = best_label;
      prediction.confidence = static_cast<float>(best_votes) / static_cast<float>(k);
      prediction.distance = finish_distance(config_.metric, prepared_queries.term(q), nearest.front().key);
      if (config_.unknown_distance && prediction.distance > *config_.unknown_distance)
        prediction.label = Prediction::kUnknown;
    }
  }
  return predictions;
}

void ClusterMemory::set_centroids(Matrix centroids) {
  if (centroids.rows() != static_cast<Eigen::Index>(clusters_.size()))
    throw std::invalid_argument("set_centroids: " + std::to_string(centroids.rows()) + " rows for " +
                                std::to_string(clusters_.size()) + " clusters");
  if (!centroids.allFinite()) throw std::invalid_argument("set_centroids: NaN or infinite values");
  storage_ = std::move(centroids);
}

std::vector<int> ClusterMemory::labels() const {
  std::vector<int> labels;
  for (const auto& [label, count] : label_counts_)
    if (count > 0) labels.push_back(label);
  std::sort(labels.begin(), labels.end());
  return labels;
}

std::size_t ClusterMemory::clusters_of(int label) const {
  const auto it = label_counts_.find(label);
  return it == label_counts_.end() ? 0 : it->second;
}

void ClusterMemory::check_invariants() const {
  std::unordered_map<int, std::size_t> counted;
  std::vector<std::uint64_t> orders;
  for (const Cluster& cluster : clusters_) {
    ++counted[cluster.label];
    orders.push_back(cluster.order);
  }
  for (const auto& [label, count] : label_counts_) {
    const std::size_t actual = counted.count(label) ? counted.at(label) : 0;
    if (actual != count) throw std::logic_error("label " + std::to_string(label) + " count is stale");
    if (config_.cap != 0 && count > config_.cap)
      throw std::logic_error("label " + std::to_string(label) + " holds " + std::to_string(count) +
                             " clusters, cap is " + std::to_string(config_.cap));
  }
  std::sort(orders.begin(), orders.end());
  if (std::adjacent_find(orders.begin(), orders.end()) != orders.end())
    throw std::logic_error("two clusters share an insertion order");
  if (static_cast<std::size_t>(storage_.rows()) < clusters_.size())
    throw std::logic_error("fewer centroid rows than clusters");
}

}  // namespace ile::memory
