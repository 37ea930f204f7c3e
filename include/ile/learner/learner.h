#pragma once
#include "ile/data/progress.h"
#include "ile/data/stream.h"
#include "ile/descriptors/descriptor.h"
#include "ile/learner/view_store.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/encoder_updater.h"
#include "ile/train/softmax_regression.h"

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

// Describes `images` in chunks of kDescribeChunk; `image_at(i)` yields image i (decoded on demand).
// `progress` hears the views described, at the start and after each chunk.
descriptors::Matrix describe_all(descriptors::Descriptor& descriptor, std::size_t count,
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

// Thesis Alg. 1 driven by batches: describe, insert (the memory policy selects what to keep), keep the views
// the memory references, and optionally update the encoder on them. With a softmax baseline the learner
// trains that classifier on each batch's descriptors instead and keeps nothing.
class Learner {
 public:
  Learner(descriptors::Descriptor& descriptor, memory::MemoryConfig memory_config,
          train::EncoderUpdater* updater = nullptr, RetrainData retrain_data = RetrainData::stored_views,
          train::SoftmaxRegression* softmax = nullptr);

  StepTimings learn(const data::Batch& batch);
  void set_progress(LearnProgress progress) { progress_ = std::move(progress); }
  std::vector<memory::Prediction> predict(const descriptors::Matrix& descriptors) const;

  descriptors::Descriptor& descriptor() { return descriptor_; }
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
  memory::ClusterMemory memory_;
  ViewStore views_;
  train::EncoderUpdater* updater_;
  RetrainData retrain_data_;
  train::SoftmaxRegression* softmax_;
  LearnProgress progress_;
};

}  // namespace ile::learner
