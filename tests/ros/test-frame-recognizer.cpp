// FrameRecognizer, the node's work without ROS: the newest frame wins and the rest count as dropped, at most
// max_rate recognitions a second, teaching from the frames kept, the Recognizer's unknown distance.
#include "cli/ile_command.h"
#include "ile/data/temp_dir.h"
#include "ros/frame_recognizer.h"

#include <gtest/gtest.h>

#include <chrono>
#include <mutex>
#include <thread>

namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using ile::ros::Frame;
using ile::ros::FrameRecognizer;
using ile::ros::FrameRecognizerOptions;

// A raw 16 px bundle of 10 Fashion-MNIST classes, made once.
const fs::path& bundle() {
  static const ile::TempDir dir("ile-test-frame-recognizer");
  static const fs::path made = [] {
    std::string failure;
    const fs::path made_bundle = ile::testing::make_raw_bundle(dir.path(), 10, failure);
    EXPECT_EQ(failure, "");
    return made_bundle;
  }();
  return made;
}

cv::Mat frame_image(int i) { return cv::Mat(32, 32, CV_8UC1, cv::Scalar(i * 20)); }

struct Published {
  std::mutex mutex;
  std::vector<std::pair<std::int64_t, std::chrono::steady_clock::time_point>> stamps;
  std::vector<ile::Recognition> recognitions;
  FrameRecognizer::Publish callback() {
    return [this](const Frame& frame, const ile::Recognition& r) {
      std::lock_guard<std::mutex> lock(mutex);
      stamps.emplace_back(frame.stamp_ns, std::chrono::steady_clock::now());
      recognitions.push_back(r);
    };
  }
  std::size_t count() {
    std::lock_guard<std::mutex> lock(mutex);
    return stamps.size();
  }
};

TEST(FrameRecognizer, AtMostMaxRateTheNewestFrameWinsAndTheOthersCountAsDropped) {
  Published published;
  FrameRecognizerOptions options;
  options.max_rate = 4;  // one recognition per 250 ms
  {
    FrameRecognizer recognizer(ile::Recognizer::open(bundle(), {1}), options, published.callback());
    for (int i = 0; i < 10; ++i) recognizer.receive({frame_image(i), i, "camera"});
    for (int i = 0; i < 100 && published.count() < 2; ++i) std::this_thread::sleep_for(20ms);
    std::this_thread::sleep_for(300ms);  // nothing more arrives: nothing more is recognised
    const ile::ros::FrameCounts counts = recognizer.counts();
    EXPECT_EQ(counts.received, 10u);
    EXPECT_EQ(counts.recognised + counts.dropped, 10u);
    EXPECT_EQ(counts.failed, 0u);
  }
  // The first frame may be taken before the others arrive; then only the newest of those waiting.
  ASSERT_GE(published.stamps.size(), 1u);
  ASSERT_LE(published.stamps.size(), 2u);
  EXPECT_EQ(published.stamps.back().first, 9);
  if (published.stamps.size() == 2)
    EXPECT_GE(published.stamps[1].second - published.stamps[0].second, 240ms);  // at most max_rate
}

TEST(FrameRecognizer, TeachesFromTheLastKeptFramesAndRefusesMoreThanAreKept) {
  Published published;
  FrameRecognizerOptions options;
  options.kept_frames = 3;
  options.autosave = false;
  FrameRecognizer recognizer(ile::Recognizer::open(bundle(), {1}), options, published.callback());
  for (int i = 0; i < 5; ++i) recognizer.receive({frame_image(i), i, "camera"});
  const ile::ros::TeachOutcome refused = recognizer.teach("gray ramp", {}, 4);
  EXPECT_FALSE(refused.success);
  EXPECT_EQ(refused.message, "last_frames is 4, but 3 frame(s) are kept (at most 3)");
  const std::size_t clusters = refused.clusters;
  const ile::ros::TeachOutcome taught = recognizer.teach("gray ramp", {}, 3);
  EXPECT_TRUE(taught.success) << taught.message;
  EXPECT_EQ(taught.message, "taught 3 view(s) of \"gray ramp\"");
  EXPECT_EQ(taught.clusters, clusters + 3);
  EXPECT_EQ(taught.labels, 11u);
  // The kept frames were 2, 3 and 4: frame 4 itself is now its own nearest cluster.
  EXPECT_EQ(recognizer.classify(frame_image(4)).label, "gray ramp");
  const ile::ros::TeachOutcome empty = recognizer.teach("x", {cv::Mat()}, 0);
  EXPECT_FALSE(empty.success);
  EXPECT_EQ(empty.message, "view 0: the image is empty");
  EXPECT_EQ(empty.labels, 11u);
}

TEST(FrameRecognizer, TheUnknownDistanceOptionOverridesTheBundlesAndMaxRateIsChecked) {
  Published published;
  ile::RecognizerOptions strict;
  strict.threads = 1;
  strict.unknown_distance = 1e-6f;
  FrameRecognizer recognizer(ile::Recognizer::open(bundle(), strict), {}, published.callback());
  const ile::Recognition recognition = recognizer.classify(frame_image(3));
  EXPECT_TRUE(recognition.unknown);
  EXPECT_EQ(recognition.label, "unknown");
  EXPECT_FALSE(recognition.top_labels.empty());  // the runners-up are still reported
  EXPECT_EQ(recognition.model_version, 0u);

  for (const double rate : {-1.0, 1e-9, 2e6}) {
    FrameRecognizerOptions options;
    options.max_rate = rate;
    EXPECT_THROW(FrameRecognizer(ile::Recognizer::open(bundle(), {1}), options, published.callback()),
                 std::invalid_argument)
        << rate;
  }
  ile::RecognizerOptions negative;
  negative.unknown_distance = -1.0f;
  EXPECT_THROW(ile::Recognizer::open(bundle(), negative), std::invalid_argument);
}

}  // namespace
