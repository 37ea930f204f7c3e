#pragma once
#include "ile/io/recognizer.h"

#include <opencv2/core/mat.hpp>

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

// What ile's ROS node does, apart from ROS, so that a ROS 2 node is a new thin layer over the same class: a
// camera stream where the newest frame wins, the last frames kept for teaching, one thread recognising, teaching
// and saving in turn, and a retrain beside them (the Recognizer keeps recognising meanwhile).
namespace ile::ros {

struct Frame {
  cv::Mat image;  // BGR or gray uint8
  std::int64_t stamp_ns = 0;
  std::string frame_id;
  std::shared_ptr<const void> pixels;  // keeps the image's pixels alive when it refers to a message's
};

struct FrameRecognizerOptions {
  double max_rate = 0;             // recognitions per second at most (1e-3 to 1e6); 0: as fast as frames come
  std::size_t kept_frames = 60;    // the last frames received, for a teach by `last_frames`
  bool autosave = true;            // save the bundle after each successful teach
};

struct TeachOutcome {
  bool success = false;
  std::string message;
  std::size_t clusters = 0;
  std::size_t labels = 0;
};

struct FrameCounts {
  std::uint64_t received = 0;
  std::uint64_t recognised = 0;
  std::uint64_t dropped = 0;  // replaced by a newer frame before they were recognised
  std::uint64_t failed = 0;   // whose recognition threw (logged)
  std::uint64_t refused = 0;  // not taken: not an image the node converts (refuse_frame)
};

class FrameRecognizer {
 public:
  using Publish = std::function<void(const Frame&, const Recognition&)>;
  // Starts the recognising thread, which calls `publish` for each frame it recognises.
  FrameRecognizer(Recognizer recognizer, FrameRecognizerOptions options, Publish publish);
  ~FrameRecognizer();  // stops the thread after the recognition under way
  FrameRecognizer(const FrameRecognizer&) = delete;
  FrameRecognizer& operator=(const FrameRecognizer&) = delete;

  // Takes a camera frame: it replaces a frame not yet recognised (which counts as dropped).
  void receive(Frame frame);
  // Counts a camera frame that could not be taken (an encoding it does not convert, a size its data lacks).
  void refuse_frame();
  // Teaches `label` from `views`, or when there are none from the last `last_frames` frames received; refuses
  // (success false, a message) a bad label, an empty view, or more frames than are kept; every view is described
  // before any is taught. With autosave, a save that fails after the teach is in the message (success stays
  // true: the views are learned).
  TeachOutcome teach(const std::string& label, const std::vector<cv::Mat>& views, std::size_t last_frames);
  // Throws std::invalid_argument for a bad image.
  Recognition classify(const cv::Mat& image);
  void save();
  // Recognizer::retrain, waiting for its end, while frames go on being recognised; with autosave the retrained
  // model is saved (a failed save is in `message`, the retrained model stays in use). Throws as retrain does.
  struct RetrainResult {
    RetrainOutcome outcome;
    std::string message;
  };
  RetrainResult retrain(const RetrainOptions& options, const RetrainReporter& progress);

  FrameCounts counts() const;
  std::size_t clusters() const { return recognizer_.clusters(); }
  std::size_t label_count() const { return recognizer_.labels().size(); }
  std::uint32_t model_version() const { return recognizer_.model_version(); }

 private:
  void recognise_frames();
  // With options_.autosave, saves and says how it went (", saved" or "; not saved: why"); else "".
  std::string autosave();

  FrameRecognizerOptions options_;
  Publish publish_;
  Recognizer recognizer_;
  mutable std::mutex frames_mutex_;
  std::condition_variable frame_arrived_;
  std::optional<Frame> newest_;  // not yet recognised
  std::deque<Frame> kept_;
  FrameCounts counts_;
  bool stopping_ = false;
  std::thread recognising_;
};

// Why `image` cannot be taught or classified ("" when it can): empty, or not 8-bit with 1 or 3 channels.
std::string image_problem(const cv::Mat& image);

}  // namespace ile::ros
