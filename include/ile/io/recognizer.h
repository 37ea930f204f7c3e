#pragma once
#include "ile/runtime/threads.h"

#include <opencv2/core/mat.hpp>

#include <cstdint>
#include <filesystem>
#include <functional>
#include <future>
#include <memory>
#include <optional>
#include <string>
#include <vector>

// The robot pipeline's API: open an exported bundle, classify views, teach new ones online.
namespace ile {

struct Recognition {
  std::string label;  // "unknown" when unknown
  int label_id = -1;  // -1 when unknown
  float confidence = 0;  // votes for the label among the k nearest centroids / k
  float distance = 0;    // to the nearest centroid
  bool unknown = false;  // nothing learned yet, or nearest centroid beyond the bundle's unknown threshold
  std::vector<std::string> top_labels;  // every label among the k nearest centroids, most votes first
  std::vector<float> top_scores;        // their votes / k
  std::uint32_t model_version = 0;      // of the encoder and memory that made it (Recognizer::model_version)
};

struct RecognizerOptions {
  // The process's compute threads (runtime::configure_threads, process-wide): by default `auto`, the cores that
  // other processes leave idle, followed between calls, since a robot's CPU is always shared and a fixed count
  // collapses beside other work. Embeddings then differ from a fixed count's only in the last bits. With auto,
  // open() also measures how many threads make one classify faster (runtime::fastest_threads, a few ms for a
  // small network) and never uses more: a 32 px MobileNetV2 is slower on two threads than on one.
  int threads = runtime::kAutoThreads;
  // Views whose nearest centroid is farther are unknown; 0 turns it off; by default the bundle's
  // memory.unknown_distance.
  std::optional<float> unknown_distance = std::nullopt;
};

struct RetrainOptions {
  // The epochs of the two phases; by default the bundle's (its run's train.head_epochs and train.all_epochs).
  std::optional<int> head_epochs = std::nullopt;
  std::optional<int> all_epochs = std::nullopt;
  // The retraining thread's compute threads, its own (runtime::set_threads_of_this_thread): classify and teach
  // keep the process's.
  int threads = 1;
};

struct RetrainProgress {
  std::string phase;      // "features", "head", "all layers" or "re-embedding"
  float progress = 0;     // of the whole retrain, from 0 to 1
  float eta_seconds = 0;  // left, at the pace so far
};
// Hears a retrain's progress (after each epoch of phase 1, each minibatch of phase 2, each chunk re-embedded);
// returning false cancels it, and the model stays as it was.
using RetrainReporter = std::function<bool(const RetrainProgress&)>;

struct RetrainOutcome {
  bool completed = false;  // false: cancelled
  std::uint32_t model_version = 0;
  std::size_t views = 0;  // trained on
  double seconds = 0;
};

// Every member but moving and destroying may be called from several threads at once: they take turns, except for
// a retrain's training and re-embedding and a save's writing, during which the others keep working on the model as
// it was. Destroying a Recognizer cancels a retrain under way and waits for its thread.
class Recognizer {
 public:
  // Reads a bundle written by `ile export` and applies `options`; throws std::runtime_error naming a missing,
  // foreign, damaged (size or SHA-256 not as the manifest records) or other-version file, or an invalid manifest
  // key.
  static Recognizer open(const std::filesystem::path& bundle, const RecognizerOptions& options = {});
  Recognizer(Recognizer&&) noexcept;
  Recognizer& operator=(Recognizer&&) noexcept;
  ~Recognizer();

  // BGR or gray uint8, any size. For descriptors whose width follows the channels (raw, hc_rgb, hog) images are
  // converted to the channels the memory was learned from.
  Recognition classify(const cv::Mat& image);
  std::vector<Recognition> classify(const std::vector<cv::Mat>& images);
  // Inserts the view as a cluster of `label` (new labels are added) with the memory's policy; no retraining.
  // Throws std::invalid_argument for a label that data::check_label refuses. A bundle with views keeps the view
  // for retraining, shrunk to the encoder's input size when larger (the encoder sees the same either way).
  void teach(const cv::Mat& image, const std::string& label);
  // Every view as a cluster of `label`, in turn; all are described before any is inserted, so a view that cannot
  // be described leaves the memory (and the labels) as they were.
  void teach(const std::vector<cv::Mat>& images, const std::string& label);
  // Writes the taught memory back into the bundle (and the views taught since the last save, in a file of their
  // own: all views once those of no cluster outweigh the rest, or after a retrain; and after a retrain its
  // encoder), atomically with the manifest's hashes of them. A save that fails leaves the bundle as it was and
  // the next save starts over.
  void save() const;

  // Thesis Ch. 8's two-phase finetune on the bundle's views, then every centroid re-embedded from its view, as the
  // learner does after a batch: with the same views, settings, epochs run and LibTorch generator, the same
  // network. It runs in a background thread with compute threads of its own (options.threads), training a copy of
  // the encoder, while classify, teach and save keep answering with the old model; the new encoder and memory
  // then replace the old together (no call sees a mix), views taught meanwhile are re-embedded too, and
  // model_version increments; save() persists it. `progress` is called from that thread. The future yields the
  // outcome, or the exception that ended the retrain (std::runtime_error for a non-finite loss), the old model
  // staying. Checked at once, throwing here: a bundle without views (`ile export --with-views`) or with fewer than
  // 2, or a retrain under way (std::logic_error); bad options (std::invalid_argument). Its random draws
  // (dropout, flips, a new label's head rows) come from a generator of its own, in the state the bundle keeps
  // (the run's, then the last retrain's): nothing else the process draws meanwhile changes its numbers. (Building
  // its copy of the encoder still seeds LibTorch's default generator, as Recognizer::open does.)
  std::future<RetrainOutcome> retrain(const RetrainOptions& options = {}, RetrainReporter progress = {});
  // Whether the bundle holds views to retrain on.
  bool has_views() const;

  std::vector<std::string> labels() const;
  std::size_t clusters() const;
  // The encoder's version: 0 as exported (the manifest's model_version), incremented by each retrain.
  std::uint32_t model_version() const;
  const std::filesystem::path& bundle() const;

 private:
  struct State;
  explicit Recognizer(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace ile
