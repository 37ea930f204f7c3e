#include "ile/lab/synth_core50.h"

#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

namespace ile::lab {
namespace {

namespace fs = std::filesystem;

using ile::TempDir;

constexpr int kObjects = 10;
constexpr int kSessions = 4;  // 1, 2 and 4 train; 3 tests
constexpr int kFrames = 6;
constexpr int kSize = 32;
constexpr int kBatches = 5;

SynthCore50Config tiny_config(const fs::path& out, std::uint64_t seed = 7) {
  SynthCore50Config config;
  config.out = out;
  config.objects = kObjects;
  config.sessions = kSessions;
  config.frames = kFrames;
  config.size = kSize;
  config.batches = kBatches;
  config.seed = seed;
  return config;
}

std::string read_file(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

std::vector<std::string> read_lines(const fs::path& file) {
  std::istringstream text(read_file(file));
  std::vector<std::string> lines;
  for (std::string line; std::getline(text, line);) lines.push_back(line);
  return lines;
}

struct Line {
  int session;
  int object;
  int frame;
  int label;
  bool operator<(const Line& other) const {
    return std::tie(session, object, frame) < std::tie(other.session, other.object, other.frame);
  }
};

// Parses a filelist, checking every line's format and that path and label agree.
std::vector<Line> read_filelist(const fs::path& file) {
  const std::string text = read_file(file);
  EXPECT_EQ(text.find('\r'), std::string::npos) << file;
  EXPECT_TRUE(!text.empty() && text.back() == '\n') << file;
  static const std::regex format(R"(s(\d+)/o(\d+)/C_(\d\d)_(\d\d)_(\d\d\d)\.png (\d+))");
  std::vector<Line> lines;
  for (const std::string& line : read_lines(file)) {
    std::smatch match;
    if (!std::regex_match(line, match, format)) {
      ADD_FAILURE() << file << ": malformed line '" << line << "'";
      continue;
    }
    const Line parsed{std::stoi(match[1]), std::stoi(match[2]), std::stoi(match[5]), std::stoi(match[6])};
    EXPECT_EQ(std::stoi(match[3]), parsed.session) << line;
    EXPECT_EQ(std::stoi(match[4]), parsed.object) << line;
    EXPECT_EQ(parsed.label, parsed.object - 1) << line;
    lines.push_back(parsed);
  }
  return lines;
}

fs::path image_file(const fs::path& out, int session, int object, int frame) {
  char name[64];
  std::snprintf(name, sizeof name, "s%d/o%d/C_%02d_%02d_%03d.png", session, object, session, object, frame);
  return out / "core50_128x128" / name;
}

std::string batch_file(int batch) { return "train_batch_0" + std::to_string(batch) + "_filelist.txt"; }

// One tiny synthetic set shared by the tests that only read it.
class SynthCore50Test : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir("ile-synth-core50");
    summary_ = synth_core50(tiny_config(dir_->path()));
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static fs::path out() { return dir_->path(); }
  static fs::path filelists() { return out() / "batches_filelists" / "NIC_v2_5" / "run0"; }

  static TempDir* dir_;
  static SynthCore50Summary summary_;
};

TempDir* SynthCore50Test::dir_ = nullptr;
SynthCore50Summary SynthCore50Test::summary_;

TEST_F(SynthCore50Test, WritesCore50sLayout) {
  EXPECT_EQ(summary_.images, std::size_t{kObjects * kSessions * kFrames});
  EXPECT_EQ(summary_.train_lines, std::size_t{kObjects * 3 * kFrames});
  EXPECT_EQ(summary_.test_lines, std::size_t{kObjects * kFrames});
  EXPECT_EQ(summary_.filelists, filelists());

  std::size_t files = 0;
  for (const fs::directory_entry& entry : fs::recursive_directory_iterator(out() / "core50_128x128")) {
    files += entry.is_regular_file();
  }
  EXPECT_EQ(files, summary_.images);
  for (int session = 1; session <= kSessions; ++session) {
    for (int object = 1; object <= kObjects; ++object) {
      for (int frame = 0; frame < kFrames; ++frame) {
        const fs::path file = image_file(out(), session, object, frame);
        const cv::Mat image = cv::imread(file.string(), cv::IMREAD_UNCHANGED);
        ASSERT_FALSE(image.empty()) << file;
        EXPECT_EQ(image.type(), CV_8UC3) << file;
        EXPECT_EQ(image.size(), cv::Size(kSize, kSize)) << file;
      }
    }
  }

  const std::vector<std::string> names = read_lines(out() / "core50_class_names.txt");
  ASSERT_EQ(names.size(), std::size_t{kObjects});
  EXPECT_EQ(names[0], "synthetic_plug_adapter1");
  EXPECT_EQ(names[4], "synthetic_plug_adapter5");
  EXPECT_EQ(names[5], "synthetic_mobile_phone1");
  EXPECT_EQ(std::set<std::string>(names.begin(), names.end()).size(), names.size());

  std::set<std::string> lists;
  for (const fs::directory_entry& entry : fs::directory_iterator(filelists())) {
    lists.insert(entry.path().filename().string());
  }
  std::set<std::string> expected = {"test_filelist.txt"};
  for (int batch = 0; batch < kBatches; ++batch) expected.insert(batch_file(batch));
  EXPECT_EQ(lists, expected);
}

TEST_F(SynthCore50Test, FirstBatchHoldsOneObjectPerCategoryFromSessionOne) {
  std::vector<Line> lines = read_filelist(filelists() / batch_file(0));
  std::sort(lines.begin(), lines.end());
  std::vector<Line> expected;
  for (int object : {1, 6}) {
    for (int frame = 0; frame < kFrames; ++frame) expected.push_back({1, object, frame, object - 1});
  }
  ASSERT_EQ(lines.size(), expected.size());
  for (std::size_t i = 0; i < lines.size(); ++i) {
    EXPECT_FALSE(lines[i] < expected[i] || expected[i] < lines[i]) << "line " << i;
  }
}

TEST_F(SynthCore50Test, TrainBatchesHoldEachTrainingPairOnceAndWhole) {
  std::map<std::pair<int, int>, std::set<int>> batches_of_pair;  // (object, session) -> batches
  std::map<std::pair<int, int>, std::multiset<int>> frames_of_pair;
  for (int batch = 0; batch < kBatches; ++batch) {
    const std::vector<Line> lines = read_filelist(filelists() / batch_file(batch));
    EXPECT_FALSE(lines.empty()) << "batch " << batch;
    for (const Line& line : lines) {
      EXPECT_NE(line.session, 3) << "test session in batch " << batch;
      batches_of_pair[{line.object, line.session}].insert(batch);
      frames_of_pair[{line.object, line.session}].insert(line.frame);
    }
  }
  std::multiset<int> all_frames;
  for (int frame = 0; frame < kFrames; ++frame) all_frames.insert(frame);
  EXPECT_EQ(batches_of_pair.size(), std::size_t{kObjects * 3});
  for (int object = 1; object <= kObjects; ++object) {
    for (int session : {1, 2, 4}) {
      const std::pair<int, int> pair(object, session);
      EXPECT_EQ(batches_of_pair[pair].size(), 1u) << "o" << object << " s" << session;
      EXPECT_EQ(frames_of_pair[pair], all_frames) << "o" << object << " s" << session;
    }
  }
}

TEST_F(SynthCore50Test, BatchLinesAreShuffled) {
  const std::vector<Line> lines = read_filelist(filelists() / batch_file(1));
  EXPECT_FALSE(std::is_sorted(lines.begin(), lines.end()));
}

TEST_F(SynthCore50Test, TestListHoldsSessionThreeInOrder) {
  const std::vector<Line> lines = read_filelist(filelists() / "test_filelist.txt");
  ASSERT_EQ(lines.size(), std::size_t{kObjects * kFrames});
  std::size_t i = 0;
  for (int object = 1; object <= kObjects; ++object) {
    for (int frame = 0; frame < kFrames; ++frame, ++i) {
      EXPECT_EQ(lines[i].session, 3);
      EXPECT_EQ(lines[i].object, object);
      EXPECT_EQ(lines[i].frame, frame);
    }
  }
}

TEST_F(SynthCore50Test, FramesMoveTheObjectAndSessionsChangeTheScene) {
  std::vector<std::string> frames;
  for (int frame = 0; frame < kFrames; ++frame) frames.push_back(read_file(image_file(out(), 1, 2, frame)));
  EXPECT_EQ(std::set<std::string>(frames.begin(), frames.end()).size(), frames.size())
      << "two frames are equal";

  // The object never reaches the corners, so they show the background only.
  const auto corner = [&](int session) {
    return cv::imread(image_file(out(), session, 2, 0).string())(cv::Rect(0, 0, 4, 4)).clone();
  };
  for (int session : {2, 3, 4}) {
    EXPECT_GT(cv::norm(corner(1), corner(session), cv::NORM_L1) / 48, 5.0) << "sessions 1 and " << session;
  }
}

TEST(SynthCore50, SameSeedSameBytesOtherSeedOtherBatches) {
  TempDir first("ile-synth-core50");
  TempDir again("ile-synth-core50");
  TempDir other("ile-synth-core50");
  synth_core50(tiny_config(first.path(), 11));
  synth_core50(tiny_config(again.path(), 11));
  synth_core50(tiny_config(other.path(), 12));
  const fs::path lists = fs::path("batches_filelists") / "NIC_v2_5" / "run0";
  for (int batch = 0; batch < kBatches; ++batch) {
    EXPECT_EQ(read_file(first.path() / lists / batch_file(batch)),
              read_file(again.path() / lists / batch_file(batch)));
  }
  EXPECT_EQ(read_file(first.path() / lists / "test_filelist.txt"),
            read_file(again.path() / lists / "test_filelist.txt"));
  for (int session : {1, 3}) {
    const std::string bytes = read_file(image_file(first.path(), session, 7, 4));
    EXPECT_FALSE(bytes.empty());
    EXPECT_EQ(bytes, read_file(image_file(again.path(), session, 7, 4)));
  }
  EXPECT_NE(read_file(first.path() / lists / batch_file(1)), read_file(other.path() / lists / batch_file(1)));
}

TEST(SynthCore50, ReportsProgressPerViewFromOneThreadAtATime) {
  TempDir dir("ile-synth-core50");
  std::vector<std::pair<std::size_t, std::size_t>> calls;
  std::atomic<int> inside{0};
  bool overlapped = false;
  synth_core50(tiny_config(dir.path()), [&](std::size_t written, std::size_t total) {
    overlapped |= ++inside > 1;
    calls.emplace_back(written, total);
    --inside;
  });
  EXPECT_FALSE(overlapped);
  const std::size_t total = kObjects * kSessions * kFrames;
  ASSERT_EQ(calls.size(), std::size_t{kObjects * kSessions});
  for (std::size_t i = 0; i < calls.size(); ++i) {
    EXPECT_EQ(calls[i], std::make_pair((i + 1) * kFrames, total));
  }
}

TEST(SynthCore50, WidensBatchNumbersBeyondOneHundred) {
  TempDir dir("ile-synth-core50");
  SynthCore50Config config;
  config.out = dir.path();
  config.objects = 50;
  config.sessions = 3;  // 2 training sessions: 100 pairs, 10 of them in batch 0
  config.frames = 1;
  config.size = 16;
  config.batches = 91;
  const SynthCore50Summary summary = synth_core50(config);
  EXPECT_EQ(summary.filelists, dir.path() / "batches_filelists" / "NIC_v2_91" / "run0");
  EXPECT_EQ(std::distance(fs::directory_iterator(summary.filelists), fs::directory_iterator()), 92);
  EXPECT_TRUE(fs::exists(summary.filelists / "train_batch_00_filelist.txt"));
  EXPECT_TRUE(fs::exists(summary.filelists / "train_batch_90_filelist.txt"));
  EXPECT_EQ(read_lines(summary.filelists / "train_batch_90_filelist.txt").size(), 1u);

  config.sessions = 4;  // 150 pairs, 140 outside batch 0
  config.batches = 101;
  const SynthCore50Summary wide = synth_core50(config);
  EXPECT_TRUE(fs::exists(wide.filelists / "train_batch_000_filelist.txt"));
  EXPECT_TRUE(fs::exists(wide.filelists / "train_batch_100_filelist.txt"));
}

struct ConfigError {
  std::string name;
  SynthCore50Config config;
  std::string option;
};

class SynthCore50ConfigTest : public ::testing::TestWithParam<ConfigError> {};

TEST_P(SynthCore50ConfigTest, NamesTheOption) {
  TempDir dir("ile-synth-core50");
  SynthCore50Config config = GetParam().config;
  if (!config.out.empty()) config.out = dir.path() / "out";
  try {
    synth_core50(config);
    FAIL() << "accepted";
  } catch (const std::invalid_argument& error) {
    EXPECT_EQ(std::string(error.what()).rfind(GetParam().option + " ", 0), 0u) << error.what();
  }
  EXPECT_FALSE(fs::exists(dir.path() / "out")) << "nothing is written for a rejected config";
}

SynthCore50Config with(void (*change)(SynthCore50Config&)) {
  SynthCore50Config config = tiny_config("placeholder");
  change(config);
  return config;
}

INSTANTIATE_TEST_SUITE_P(
    SynthCore50, SynthCore50ConfigTest,
    ::testing::Values(
        ConfigError{"NoOut", with([](SynthCore50Config& c) { c.out.clear(); }), "--out"},
        ConfigError{"NoObjects", with([](SynthCore50Config& c) { c.objects = 0; }), "--objects"},
        ConfigError{"TooManyObjects", with([](SynthCore50Config& c) { c.objects = 51; }), "--objects"},
        ConfigError{"NoTestSession", with([](SynthCore50Config& c) { c.sessions = 2; }), "--sessions"},
        ConfigError{"NoFrames", with([](SynthCore50Config& c) { c.frames = 0; }), "--frames"},
        ConfigError{"TooManyFrames", with([](SynthCore50Config& c) { c.frames = 1001; }), "--frames"},
        ConfigError{"TooSmall", with([](SynthCore50Config& c) { c.size = 15; }), "--size"},
        ConfigError{"OneBatch", with([](SynthCore50Config& c) { c.batches = 1; }), "--batches"},
        // 30 training pairs, 2 of them in batch 0: at most 1 + 28 batches
        ConfigError{"MoreBatchesThanPairs", with([](SynthCore50Config& c) { c.batches = 30; }), "--batches"}),
    [](const ::testing::TestParamInfo<ConfigError>& info) { return info.param.name; });

TEST(SynthCore50, AcceptsAsManyBatchesAsPairs) {
  TempDir dir("ile-synth-core50");
  SynthCore50Config config = tiny_config(dir.path());
  config.frames = 1;
  config.batches = 29;
  EXPECT_EQ(synth_core50(config).train_lines, std::size_t{kObjects * 3});
}

}  // namespace
}  // namespace ile::lab
