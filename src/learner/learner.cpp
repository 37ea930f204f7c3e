#include "ile/learner/learner.h"

#include "ile/data/clock.h"
#include "ile/dist/world.h"

#include <ATen/ATen.h>

#include <chrono>
#include <stdexcept>
#include <string>

namespace ile::learner {

std::string origin_of(const data::Sample& sample) { return sample.origin.empty() ? sample.path : sample.origin; }

void require_memory_width(const memory::ClusterMemory& memory, const descriptors::Matrix& described,
                          const std::string& what) {
  if (memory.size() == 0 || static_cast<std::size_t>(described.cols()) == memory.dimension()) return;
  throw std::invalid_argument(what + " describe(s) to " + std::to_string(described.cols()) +
                              " values, but the memory holds " + std::to_string(memory.dimension()) +
                              "-value descriptors: with the raw, hc_rgb and hog descriptors the width follows the "
                              "number of channels, so all images must be gray or all colour");
}

namespace {

descriptors::Matrix describe_range(descriptors::Descriptor& descriptor, std::size_t begin, std::size_t end,
                                   const std::function<cv::Mat(std::size_t)>& image_at,
                                   const data::Progress& progress) {
  descriptors::Matrix all;
  std::vector<cv::Mat> chunk;
  const std::size_t count = end - begin;
  if (progress) progress(0, count);
  for (std::size_t start = 0; start < count; start += kDescribeChunk) {
    chunk.clear();
    for (std::size_t i = start; i < std::min(count, start + kDescribeChunk); ++i) chunk.push_back(image_at(begin + i));
    const descriptors::Matrix part = descriptor.describe(chunk);
    if (all.size() == 0) all.resize(static_cast<Eigen::Index>(count), part.cols());
    all.middleRows(static_cast<Eigen::Index>(start), part.rows()) = part;
    if (progress) progress(start + chunk.size(), count);
  }
  return all;
}

}  // namespace

descriptors::Matrix describe_all(dist::World& world, descriptors::Descriptor& descriptor, std::size_t count,
                                 const std::function<cv::Mat(std::size_t)>& image_at,
                                 const data::Progress& progress) {
  if (world.size() == 1 || count == 0) return describe_range(descriptor, 0, count, image_at, progress);
  // Each rank describes its shard; all gather the rest, so that every rank ends with the same rows.
  const auto size = static_cast<int64_t>(count);
  const auto [begin, end] = dist::shard(size, world.rank(), world.size());
  const descriptors::Matrix mine = describe_range(descriptor, static_cast<std::size_t>(begin),
                                                  static_cast<std::size_t>(end), image_at, progress);
  at::Tensor width = at::full({1}, static_cast<int64_t>(mine.cols()), at::kLong);
  if (size < world.size()) world.all_reduce_max(width, "the descriptor width");  // some shards are empty
  const int64_t columns = width.item<int64_t>();
  const at::Tensor part = mine.size() == 0 ? at::empty({0, columns}, at::kFloat)
                                           : at::from_blob(const_cast<float*>(mine.data()), {mine.rows(), columns},
                                                           at::kFloat);
  const at::Tensor gathered = dist::all_gather_shards(world, part, size, "descriptors").contiguous();
  descriptors::Matrix all(static_cast<Eigen::Index>(count), static_cast<Eigen::Index>(columns));
  std::copy_n(gathered.data_ptr<float>(), gathered.numel(), all.data());
  return all;
}

Learner::Learner(descriptors::Descriptor& descriptor, memory::MemoryConfig memory_config,
                 train::EncoderUpdater* updater, RetrainData retrain_data, dist::World& world)
    : descriptor_(descriptor),
      world_(world),
      memory_(memory_config),
      classifier_(memory_),
      updater_(updater),
      retrain_data_(retrain_data) {}

Learner::Learner(descriptors::Descriptor& descriptor, memory::Classifier& classifier, dist::World& world)
    : descriptor_(descriptor), world_(world), memory_(memory::MemoryConfig{}), classifier_(classifier) {}

StepTimings Learner::learn(const data::Batch& batch) {
  StepTimings timings;
  auto start = std::chrono::steady_clock::now();
  // All images are kept (as views), though with several ranks each describes only its shard of them.
  std::vector<cv::Mat> images;
  images.reserve(batch.size());
  for (const data::Sample& sample : batch) images.push_back(data::load_image(sample));
  const descriptors::Matrix described = describe_all(world_, descriptor_, batch.size(), [&](std::size_t i) {
    return images[i];
  }, progress_.describe);
  timings.describe = seconds_since(start);

  start = std::chrono::steady_clock::now();
  if (!batch.empty())
    require_memory_width(memory_, described,
                         "the training views of this batch (the first: " + origin_of(batch[0]) + ")");
  std::vector<int> labels;
  std::vector<std::uint64_t> view_ids;
  for (std::size_t i = 0; i < batch.size(); ++i) {
    labels.push_back(batch[i].label);
    view_ids.push_back(views_.add(images[i], batch[i].label));
  }
  for (const std::uint64_t dropped : classifier_.add(described, labels, view_ids)) views_.erase(dropped);
  timings.insert = seconds_since(start);

  if (updater_ != nullptr) {
    start = std::chrono::steady_clock::now();
    std::vector<cv::Mat> training_views = images;
    std::vector<int> training_labels = labels;
    if (retrain_data_ == RetrainData::stored_views) {
      training_views.clear();
      training_labels.clear();
      for (const memory::Cluster& cluster : memory_.clusters()) {
        const ViewStore::View& view = views_.at(cluster.view_id);
        training_views.push_back(view.image);
        training_labels.push_back(view.label);
      }
    }
    const bool changed = updater_->update(training_views, training_labels);
    timings.update = seconds_since(start);
    if (changed) {
      start = std::chrono::steady_clock::now();
      reembed();
      timings.reembed = seconds_since(start);
    }
  }
  return timings;
}

void Learner::reembed() {
  const auto& clusters = memory_.clusters();
  descriptors::Matrix centroids = describe_all(world_, descriptor_, clusters.size(), [&](std::size_t i) {
    return views_.at(clusters[i].view_id).image;
  }, progress_.reembed);
  for (Eigen::Index i = 0; i < centroids.rows(); ++i)
    if (!centroids.row(i).allFinite())
      throw std::runtime_error("re-embedding the stored views: the embedding of view " +
                               std::to_string(clusters[static_cast<std::size_t>(i)].view_id) + " (label " +
                               std::to_string(clusters[static_cast<std::size_t>(i)].label) + ") is not finite");
  memory_.set_centroids(std::move(centroids));
}

std::vector<memory::Prediction> Learner::predict(const descriptors::Matrix& descriptors) const {
  return classifier_.predict(descriptors);
}

std::size_t Learner::stored_bytes() const {
  return views_.bytes() + memory_.size() * memory_.dimension() * sizeof(float);
}

void Learner::restore(memory::MemoryState memory, std::uint64_t next_view_id,
                      std::vector<std::pair<std::uint64_t, ViewStore::View>> views) {
  memory_.restore(std::move(memory));
  views_.restore(next_view_id, std::move(views));
  for (const memory::Cluster& cluster : memory_.clusters()) {
    if (!views_.contains(cluster.view_id))
      throw std::invalid_argument("checkpoint: cluster view " + std::to_string(cluster.view_id) + " is not stored");
  }
}

}  // namespace ile::learner
