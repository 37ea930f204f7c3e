#include "frame_recognizer.h"

#include "ile/data/label.h"
#include "ile/runtime/threads.h"

#include <chrono>
#include <stdexcept>

#include <spdlog/spdlog.h>

namespace ile::ros {

std::string image_problem(const cv::Mat& image) {
  if (image.empty()) return "the image is empty";
  if (image.depth() != CV_8U || (image.channels() != 1 && image.channels() != 3))
    return "the image is not 8-bit gray or BGR";
  return "";
}

FrameRecognizer::FrameRecognizer(Recognizer recognizer, FrameRecognizerOptions options, Publish publish)
    : options_(options), publish_(std::move(publish)), recognizer_(std::move(recognizer)) {
  if (!(options_.max_rate == 0 || (options_.max_rate >= 1e-3 && options_.max_rate <= 1e6)))
    throw std::invalid_argument("max_rate must be 0 (no limit) or from 0.001 to 1e6 recognitions per second");
  recognising_ = std::thread([this] { recognise_frames(); });
}

FrameRecognizer::~FrameRecognizer() {
  {
    std::lock_guard<std::mutex> lock(frames_mutex_);
    stopping_ = true;
  }
  frame_arrived_.notify_all();
  recognising_.join();
}

void FrameRecognizer::receive(Frame frame) {
  {
    std::lock_guard<std::mutex> lock(frames_mutex_);
    ++counts_.received;
    if (newest_) ++counts_.dropped;
    newest_ = frame;
    kept_.push_back(std::move(frame));
    while (kept_.size() > options_.kept_frames) kept_.pop_front();
  }
  frame_arrived_.notify_one();
}

void FrameRecognizer::refuse_frame() {
  std::lock_guard<std::mutex> lock(frames_mutex_);
  ++counts_.refused;
}

void FrameRecognizer::recognise_frames() {
  using Clock = std::chrono::steady_clock;
  runtime::adopt_process_threads();
  const auto interval = options_.max_rate > 0 ? std::chrono::duration_cast<Clock::duration>(
                                                    std::chrono::duration<double>(1.0 / options_.max_rate))
                                              : Clock::duration::zero();
  Clock::time_point last_publication = Clock::now() - interval, last_warning;
  for (;;) {
    Frame frame;
    {
      std::unique_lock<std::mutex> lock(frames_mutex_);
      frame_arrived_.wait(lock, [this] { return stopping_ || newest_.has_value(); });
      if (stopping_) return;
      // At most max_rate: frames that arrive meanwhile replace one another, so the newest is recognised.
      if (frame_arrived_.wait_until(lock, last_publication + interval, [this] { return stopping_; })) return;
      frame = std::move(*newest_);
      newest_.reset();
    }
    try {
      const Recognition recognition = recognizer_.classify(frame.image);
      last_publication = Clock::now();
      publish_(frame, recognition);
      std::lock_guard<std::mutex> lock(frames_mutex_);
      ++counts_.recognised;
    } catch (const std::exception& e) {  // one frame's failure: the stream goes on
      std::uint64_t failed = 0;
      {
        std::lock_guard<std::mutex> lock(frames_mutex_);
        failed = ++counts_.failed;
      }
      if (failed == 1 || Clock::now() - last_warning > std::chrono::seconds(5)) {  // not 30 lines a second
        spdlog::warn("a frame could not be recognised ({} so far): {}", failed, e.what());
        last_warning = Clock::now();
      }
    }
  }
}

TeachOutcome FrameRecognizer::teach(const std::string& label, const std::vector<cv::Mat>& views,
                                    std::size_t last_frames) {
  TeachOutcome outcome;
  std::vector<cv::Mat> images = views;
  if (images.empty()) {
    std::lock_guard<std::mutex> lock(frames_mutex_);
    if (last_frames == 0) {
      outcome.message = "no views given and last_frames is 0";
    } else if (last_frames > kept_.size()) {
      outcome.message = "last_frames is " + std::to_string(last_frames) + ", but " + std::to_string(kept_.size()) +
                        " frame(s) are kept (at most " + std::to_string(options_.kept_frames) + ")";
    } else {
      // Copies: the Recognizer keeps its views, and a frame's pixels may be a message's.
      for (auto frame = kept_.end() - static_cast<std::ptrdiff_t>(last_frames); frame != kept_.end(); ++frame)
        images.push_back(frame->image.clone());
    }
  }
  try {
    data::check_label(label);
  } catch (const std::invalid_argument& e) {
    outcome.message = e.what();
  }
  for (std::size_t i = 0; i < images.size() && outcome.message.empty(); ++i)
    if (const std::string problem = image_problem(images[i]); !problem.empty())
      outcome.message = "view " + std::to_string(i) + ": " + problem;

  if (outcome.message.empty()) {
    recognizer_.teach(images, label);
    outcome.success = true;
    outcome.message = "taught " + std::to_string(images.size()) + " view(s) of \"" + label + "\"" + autosave();
  }
  outcome.clusters = recognizer_.clusters();
  outcome.labels = recognizer_.labels().size();
  return outcome;
}

Recognition FrameRecognizer::classify(const cv::Mat& image) {
  if (const std::string problem = image_problem(image); !problem.empty()) throw std::invalid_argument(problem);
  return recognizer_.classify(image);
}

void FrameRecognizer::save() { recognizer_.save(); }

std::string FrameRecognizer::autosave() {
  if (!options_.autosave) return "";
  try {
    recognizer_.save();
    return ", saved";
  } catch (const std::exception& e) {
    return "; not saved: " + std::string(e.what());
  }
}

FrameRecognizer::RetrainResult FrameRecognizer::retrain(const RetrainOptions& options,
                                                        const RetrainReporter& progress) {
  RetrainResult result{recognizer_.retrain(options, progress).get(), ""};
  const RetrainOutcome& o = result.outcome;
  if (!o.completed) {
    result.message = "cancelled: model version " + std::to_string(o.model_version) + " stays";
    return result;
  }
  result.message = fmt::format("retrained on {} views in {:.1f} s: model version {}", o.views, o.seconds,
                               o.model_version) + autosave();
  return result;
}

FrameCounts FrameRecognizer::counts() const {
  std::lock_guard<std::mutex> lock(frames_mutex_);
  return counts_;
}

}  // namespace ile::ros
