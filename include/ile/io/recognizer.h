#pragma once
#include "ile/runtime/threads.h"

#include <opencv2/core/mat.hpp>

#include <filesystem>
#include <memory>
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
};

struct RecognizerOptions {
  // The process's compute threads (runtime::configure_threads, process-wide): by default `auto`, the cores that
  // other processes leave idle, followed between calls, since a robot's CPU is always shared and a fixed count
  // collapses beside other work. Embeddings then differ from a fixed count's only in the last bits.
  int threads = runtime::kAutoThreads;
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

  Recognition classify(const cv::Mat& image);  // BGR or gray uint8, any size
  std::vector<Recognition> classify(const std::vector<cv::Mat>& images);
  // Inserts the view as a cluster of `label` (new labels are added) with the memory's policy; no retraining.
  // Throws std::invalid_argument for a label that data::check_label refuses.
  void teach(const cv::Mat& image, const std::string& label);
  // Writes the taught memory back into the bundle, atomically with the manifest's hashes of it.
  void save() const;

  const std::vector<std::string>& labels() const;
  const std::filesystem::path& bundle() const;

 private:
  struct State;
  explicit Recognizer(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace ile
