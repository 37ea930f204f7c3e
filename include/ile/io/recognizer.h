#pragma once
#include "ile/runtime/threads.h"

#include <opencv2/core/mat.hpp>

#include <cstdint>
#include <filesystem>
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
};

struct RecognizerOptions {
  // The process's compute threads (runtime::configure_threads, process-wide): by default `auto`, the cores that
  // other processes leave idle, followed between calls, since a robot's CPU is always shared and a fixed count
  // collapses beside other work. Embeddings then differ from a fixed count's only in the last bits.
  int threads = runtime::kAutoThreads;
  // Views whose nearest centroid is farther are unknown; by default the bundle's memory.unknown_distance.
  std::optional<float> unknown_distance = std::nullopt;
};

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
  // Throws std::invalid_argument for a label that data::check_label refuses.
  void teach(const cv::Mat& image, const std::string& label);
  // Every view as a cluster of `label`, in turn; all are described before any is inserted, so a view that cannot
  // be described leaves the memory (and the labels) as they were.
  void teach(const std::vector<cv::Mat>& images, const std::string& label);
  // Writes the taught memory back into the bundle, atomically with the manifest's hashes of it.
  void save() const;

  const std::vector<std::string>& labels() const;
  std::size_t clusters() const;
  // The encoder's version: 0 as exported (the manifest's model_version).
  std::uint32_t model_version() const;
  const std::filesystem::path& bundle() const;

 private:
  struct State;
  explicit Recognizer(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace ile
