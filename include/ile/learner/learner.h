#pragma once
#include "ile/data/progress.h"
#include "ile/data/stream.h"
#include "ile/descriptors/descriptor.h"
#include "ile/dist/world.h"
#include "ile/learner/view_store.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/encoder_updater.h"

#include <functional>
#include <string>
#include <vector>

namespace ile::learner {

struct StepTimings {
  double describe = 0;  // seconds to describe the new batch
  double insert = 0;    // memory inserts, merges and removals
  double update = 0;    // encoder update (0 without an updater)
  double reembed = 0;   // re-describing the stored views after an update
};

// Views described per call, so that a large batch never needs all its descriptors' inputs at once.
inline constexpr std::size_t kDescribeChunk = 256;

// Throws std::invalid_argument, naming `what` was described, when `described` rows are not as wide as the
// memory's (a non-empty memory). A static descriptor's width follows the images' channels, so gray and colour
// images cannot share one memory: the message says so.
// Where a sample came from, for messages: its origin ("manifest.csv:12"), else its path.
std::string origin_of(const data::Sample& sample);

void require_memory_width(const memory::ClusterMemory& memory, const descriptors::Matrix& described,
                          const std::string& what);

// Describes `images` in chunks of kDescribeChunk; `image_at(i)` yields image i (decoded on demand). On several
// ranks of `world` each describes its shard and all gather the rest, so that every rank ends with every row.
// `progress` hears the views described, at the start and after each chunk.
descriptors::Matrix describe_all(dist::World& world, descriptors::Descriptor& descriptor, std::size_t count,
                                 const std::function<cv::Mat(std::size_t)>& image_at,
                                 const data::Progress& progress = {});

// What an encoder update trains on: the views the memory keeps (ILE, thesis Ch. 8) or only the batch just
// learned (the catastrophic-forgetting probe of Fig. 8.4).
enum class RetrainData { stored_views, batch };

// What a learning step reports while it runs (the encoder update reports through its updater).
struct LearnProgress {
  data::Progress describe;  // the new batch's views
  data::Progress reembed;   // the stored views, after an encoder update
};

// Thesis Alg. 1 driven by batches: describe, add to the classifier (the memory policy selects what to keep),
// keep the views it refers to, and optionally update the encoder on them. Describing is shared by the ranks of
// `world` (which must outlive the learner; an updater is given its own).
class Learner {
 public:
  // ILE: the cluster memory of `memory_config` classifies; `updater`, if any, retrains on `retrain_data`.
  Learner(descriptors::Descriptor& descriptor, memory::MemoryConfig memory_config,
          train::EncoderUpdater* updater = nullptr, RetrainData retrain_data = RetrainData::stored_views,
          dist::World& world = dist::alone());
  // A baseline: `classifier` (e.g. train::SoftmaxRegression, which keeps no views) learns each batch's
  // descriptors and classifies; the cluster memory stays empty.
  Learner(descriptors::Descriptor& descriptor, memory::Classifier& classifier, dist::World& world = dist::alone());
  Learner(const Learner&) = delete;  // classifier_ may refer to memory_
  Learner& operator=(const Learner&) = delete;

  StepTimings learn(const data::Batch& batch);
  void set_progress(LearnProgress progress) { progress_ = std::move(progress); }
  std::vector<memory::Prediction> predict(const descriptors::Matrix& descriptors) const;

  descriptors::Descriptor& descriptor() { return descriptor_; }
  dist::World& world() const { return world_; }
  const memory::ClusterMemory& memory() const { return memory_; }
  const ViewStore& views() const { return views_; }
  // Stored data as in thesis Table 8.4: the views' pixels plus the centroids.
  std::size_t stored_bytes() const;
  // Continues from a checkpoint: the memory and the views it references.
  void restore(memory::MemoryState memory, std::uint64_t next_view_id,
               std::vector<std::pair<std::uint64_t, ViewStore::View>> views);

 private:
  void reembed();

  descriptors::Descriptor& descriptor_;
  dist::World& world_;
  memory::ClusterMemory memory_;
  ViewStore views_;
  memory::Classifier& classifier_;  // memory_, or a baseline's
  train::EncoderUpdater* updater_ = nullptr;
  RetrainData retrain_data_ = RetrainData::stored_views;
  LearnProgress progress_;
};

}  // namespace ile::learner
