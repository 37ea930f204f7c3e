#include "ile/descriptors/bow_orb.h"
#include "ile/descriptors/factory.h"

#include "ile/data/temp_dir.h"
#include "support.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

namespace ile::descriptors {
namespace {

namespace fs = std::filesystem;

constexpr int kSide = BowOrbDescriptor::kDefaultSide;
constexpr int kWords = 16;

// Random rectangles, circles and noise: many corners, so ORB finds plenty of keypoints.
cv::Mat textured_image(std::uint64_t seed) {
  cv::RNG rng(seed);
  cv::Mat image(kSide, kSide, CV_8UC3, cv::Scalar::all(rng.uniform(0, 256)));
  for (int shape = 0; shape < 40; ++shape) {
    const cv::Scalar colour(rng.uniform(0, 256), rng.uniform(0, 256), rng.uniform(0, 256));
    const cv::Point corner(rng.uniform(0, kSide), rng.uniform(0, kSide));
    if (shape % 2 == 0) {
      const cv::Point extent(rng.uniform(4, 24), rng.uniform(4, 24));
      cv::rectangle(image, corner, corner + extent, colour, cv::FILLED);
    } else {
      cv::circle(image, corner, rng.uniform(3, 12), colour, cv::FILLED);
    }
  }
  cv::Mat noise(image.size(), image.type());
  rng.fill(noise, cv::RNG::UNIFORM, 0, 32);
  return image + noise;
}

std::vector<cv::Mat> textured_images(int count) {
  std::vector<cv::Mat> images;
  for (int i = 0; i < count; ++i) images.push_back(textured_image(static_cast<std::uint64_t>(i) + 1));
  return images;
}

// Built once: k-means is the slow part of this suite.
const OrbVocabulary& shared_vocabulary() {
  static const OrbVocabulary vocabulary = OrbVocabulary::build(textured_images(8), kWords, kSide, 7);
  return vocabulary;
}

using ile::TempDir;

using ile::testing::expect_throw_with;

TEST(OrbFeatures, TexturedImageHasFeaturesBlankHasNone) {
  const cv::Mat features = orb_features(textured_image(1), kSide);
  EXPECT_GT(features.rows, 50);
  EXPECT_EQ(features.cols, 32);
  EXPECT_EQ(features.type(), CV_8U);
  EXPECT_EQ(orb_features(cv::Mat(kSide, kSide, CV_8UC3, cv::Scalar::all(90)), kSide).rows, 0);
  // A smaller side gets a smaller patch instead of losing every keypoint to the border.
  EXPECT_GT(orb_features(textured_image(1), 64).rows, 0);
}

TEST(OrbVocabulary, BuildGivesTheRequestedWords) {
  const OrbVocabulary& vocabulary = shared_vocabulary();
  EXPECT_EQ(vocabulary.words(), kWords);
  EXPECT_EQ(vocabulary.centers().cols, 256);
  EXPECT_EQ(vocabulary.centers().type(), CV_32F);
}

TEST(OrbVocabulary, BuildIsDeterministicForASeed) {
  const std::vector<cv::Mat> images = textured_images(3);
  const OrbVocabulary first = OrbVocabulary::build(images, 8, kSide, 3);
  const OrbVocabulary second = OrbVocabulary::build(images, 8, kSide, 3);
  EXPECT_EQ(cv::norm(first.centers(), second.centers(), cv::NORM_INF), 0.0);
}

TEST(OrbVocabulary, BuildNeedsAtLeastOneFeaturePerWord) {
  const std::vector<cv::Mat> blank(2, cv::Mat(kSide, kSide, CV_8UC1, cv::Scalar::all(0)));
  expect_throw_with<std::invalid_argument>([&] { OrbVocabulary::build(blank, 4, kSide, 0); }, "features");
}

TEST(OrbVocabulary, SaveLoadRoundTrip) {
  const TempDir dir;
  for (const char* name : {"vocabulary.yml", "vocabulary.yml.gz"}) {
    const fs::path file = dir.path() / name;
    shared_vocabulary().save(file);
    const OrbVocabulary loaded = OrbVocabulary::load(file);
    ASSERT_EQ(loaded.words(), kWords) << name;
    EXPECT_EQ(cv::norm(loaded.centers(), shared_vocabulary().centers(), cv::NORM_INF), 0.0) << name;
  }
}

TEST(OrbVocabulary, LoadFailuresNameTheFile) {
  const TempDir dir;
  const fs::path missing = dir.path() / "missing.yml";
  expect_throw_with<std::runtime_error>([&] { OrbVocabulary::load(missing); }, missing.string());

  const fs::path foreign = dir.path() / "foreign.yml";
  {
    cv::FileStorage storage(foreign.string(), cv::FileStorage::WRITE);
    storage << "format" << "something-else" << "centers" << cv::Mat::zeros(2, 256, CV_32F);
  }
  expect_throw_with<std::runtime_error>([&] { OrbVocabulary::load(foreign); }, foreign.string());

  const fs::path text = dir.path() / "notes.yml";
  std::ofstream(text) << "not: [a vocabulary\n";
  expect_throw_with<std::runtime_error>([&] { OrbVocabulary::load(text); }, text.string());
}

TEST(OrbVocabulary, AssignPicksTheNearestCentre) {
  // Centres: all bits 0, all bits 1, and the first 128 bits set.
  cv::Mat centers = cv::Mat::zeros(3, 256, CV_32F);
  centers.row(1).setTo(1.0f);
  centers(cv::Range(2, 3), cv::Range(0, 128)).setTo(1.0f);
  const OrbVocabulary vocabulary(centers);

  cv::Mat orb_descriptors = cv::Mat::zeros(4, 32, CV_8U);
  orb_descriptors.row(1).setTo(0xFF);
  orb_descriptors(cv::Range(2, 3), cv::Range(0, 16)).setTo(0xFF);  // exactly centre 2
  orb_descriptors(cv::Range(3, 4), cv::Range(0, 3)).setTo(0xFF);   // 24 bits set: closest to all zeros
  EXPECT_EQ(vocabulary.assign(orb_descriptors), (std::vector<int>{0, 1, 2, 0}));
}

TEST(BowOrbDescriptor, TexturedImageSumsToOneBlankIsZero) {
  BowOrbDescriptor descriptor(shared_vocabulary());
  const cv::Mat blank(kSide, kSide, CV_8UC3, cv::Scalar::all(200));
  const Matrix descriptors = descriptor.describe({textured_image(42), blank});
  ASSERT_EQ(descriptors.rows(), 2);
  ASSERT_EQ(descriptors.cols(), kWords);
  EXPECT_NEAR(descriptors.row(0).sum(), 1.0f, 1e-5f);
  EXPECT_GE(descriptors.row(0).minCoeff(), 0.0f);
  EXPECT_EQ(descriptors.row(1).cwiseAbs().maxCoeff(), 0.0f);
}

TEST(BowOrbDescriptor, FactoryLoadsTheVocabulary) {
  const TempDir dir;
  const fs::path file = dir.path() / "vocabulary.yml.gz";
  shared_vocabulary().save(file);
  const auto descriptor = make_descriptor({"bow_orb", 0, file});
  EXPECT_EQ(descriptor->name(), "bow_orb");
  EXPECT_EQ(descriptor->describe({textured_image(5)}).cols(), kWords);
  expect_throw_with<std::runtime_error>([&] { make_descriptor({"bow_orb", 0, dir.path() / "none.yml"}); },
                                        "none.yml");
}

}  // namespace
}  // namespace ile::descriptors
