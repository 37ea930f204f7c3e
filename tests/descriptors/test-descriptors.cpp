#include "ile/descriptors/factory.h"
#include "ile/descriptors/hc_rgb.h"
#include "ile/descriptors/hog.h"
#include "ile/descriptors/raw.h"
#include "ile/vision/image.h"
#include "support.h"

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>
#include <opencv2/objdetect.hpp>

#include <stdexcept>
#include <string>

namespace ile::descriptors {
namespace {

using ile::testing::expect_throw_with;

cv::Mat gradient_image(int rows, int cols) {
  cv::Mat image(rows, cols, CV_8UC3);
  for (int r = 0; r < rows; ++r) {
    for (int c = 0; c < cols; ++c) {
      image.at<cv::Vec3b>(r, c) = cv::Vec3b(cv::saturate_cast<uchar>(r * 3), cv::saturate_cast<uchar>(c * 3),
                                            cv::saturate_cast<uchar>(r + c));
    }
  }
  cv::circle(image, cv::Point(cols / 2, rows / 2), rows / 4, cv::Scalar(250, 10, 120), cv::FILLED);
  return image;
}

TEST(Vision, ResizeSquareShrinksEnlargesAndKeeps) {
  const cv::Mat image = gradient_image(40, 60);
  EXPECT_EQ(vision::resize_square(image, 16).size(), cv::Size(16, 16));
  EXPECT_EQ(vision::resize_square(image, 100).size(), cv::Size(100, 100));
  EXPECT_EQ(vision::resize_square(image, 16).channels(), 3);
  const cv::Mat kept = vision::resize_square(image, 0);
  EXPECT_EQ(kept.size(), image.size());
  EXPECT_EQ(kept.data, image.data);
}

TEST(Vision, ResizeSquareUsesAreaWhenShrinking) {
  cv::Mat image(4, 4, CV_8UC1);
  for (int i = 0; i < 16; ++i) image.data[i] = static_cast<uchar>(i * 10);
  // Area interpolation to 2x2 averages each 2x2 block: (0 + 10 + 40 + 50) / 4 = 25.
  EXPECT_EQ(vision::resize_square(image, 2).at<uchar>(0, 0), 25);
}

TEST(Vision, ToGray) {
  const cv::Mat bgr(2, 2, CV_8UC3, cv::Scalar(0, 0, 255));
  const cv::Mat gray = vision::to_gray(bgr);
  EXPECT_EQ(gray.channels(), 1);
  EXPECT_EQ(gray.at<uchar>(0, 0), 76);  // 0.299 * 255, so the input was read as BGR
  const cv::Mat bgra(2, 2, CV_8UC4, cv::Scalar(0, 0, 255, 255));
  EXPECT_EQ(vision::to_gray(bgra).at<uchar>(1, 1), 76);
  const cv::Mat already_gray(2, 2, CV_8UC1, cv::Scalar(9));
  EXPECT_EQ(vision::to_gray(already_gray).data, already_gray.data);
}

TEST(Raw, ScalesAndFlattensRowMajorWithInterleavedChannels) {
  cv::Mat image(2, 2, CV_8UC3);
  image.at<cv::Vec3b>(0, 0) = cv::Vec3b(0, 51, 102);
  image.at<cv::Vec3b>(0, 1) = cv::Vec3b(153, 204, 255);
  image.at<cv::Vec3b>(1, 0) = cv::Vec3b(255, 0, 0);
  image.at<cv::Vec3b>(1, 1) = cv::Vec3b(0, 0, 51);
  RawDescriptor raw;
  const Matrix descriptors = raw.describe({image, image});
  ASSERT_EQ(descriptors.rows(), 2);
  ASSERT_EQ(descriptors.cols(), 12);
  const float expected[12] = {0.0f, 0.2f, 0.4f, 0.6f, 0.8f, 1.0f, 1.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.2f};
  for (int i = 0; i < 12; ++i) {
    EXPECT_FLOAT_EQ(descriptors(0, i), expected[i]) << "value " << i;
    EXPECT_FLOAT_EQ(descriptors(1, i), expected[i]) << "value " << i;
  }
}

TEST(Raw, ResizesWhenSideIsSet) {
  RawDescriptor raw(8);
  const Matrix descriptors = raw.describe({gradient_image(20, 30), gradient_image(10, 10)});
  EXPECT_EQ(descriptors.rows(), 2);
  EXPECT_EQ(descriptors.cols(), 8 * 8 * 3);
  EXPECT_GE(descriptors.minCoeff(), 0.0f);
  EXPECT_LE(descriptors.maxCoeff(), 1.0f);
}

TEST(Raw, RejectsSizeOrChannelMismatchNamingTheImage) {
  RawDescriptor raw;
  const cv::Mat small(2, 2, CV_8UC3, cv::Scalar::all(0));
  const cv::Mat large(3, 3, CV_8UC3, cv::Scalar::all(0));
  const cv::Mat gray(2, 2, CV_8UC1, cv::Scalar::all(0));
  expect_throw_with<std::invalid_argument>([&] { raw.describe({small, small, large}); }, "image 2");
  expect_throw_with<std::invalid_argument>([&] { raw.describe({small, gray}); }, "image 1");
}

TEST(Raw, EmptyBatchGivesNoRows) {
  RawDescriptor raw;
  EXPECT_EQ(raw.describe({}).rows(), 0);
}

TEST(HcRgb, SolidColourFillsOneBinPerChannelInRgbOrder) {
  // BGR (10, 100, 250): R = 250 -> bin 7, G = 100 -> bin 3, B = 10 -> bin 0.
  const cv::Mat image(5, 7, CV_8UC3, cv::Scalar(10, 100, 250));
  HcRgbDescriptor hc_rgb;
  const Matrix descriptors = hc_rgb.describe({image});
  ASSERT_EQ(descriptors.cols(), 3 * HcRgbDescriptor::kBins);
  Eigen::RowVectorXf expected = Eigen::RowVectorXf::Zero(24);
  expected(0 * 8 + 7) = 1.0f;
  expected(1 * 8 + 3) = 1.0f;
  expected(2 * 8 + 0) = 1.0f;
  EXPECT_EQ(descriptors.row(0), expected);
}

TEST(HcRgb, EachHistogramSumsToOne) {
  HcRgbDescriptor hc_rgb;
  const Matrix descriptors = hc_rgb.describe({gradient_image(30, 40)});
  for (int channel = 0; channel < 3; ++channel) {
    EXPECT_NEAR(descriptors.block(0, channel * 8, 1, 8).sum(), 1.0f, 1e-6f);
  }
}

TEST(HcRgb, GrayGivesOneHistogram) {
  cv::Mat image(2, 2, CV_8UC1);
  image.at<uchar>(0, 0) = 0;
  image.at<uchar>(0, 1) = 31;
  image.at<uchar>(1, 0) = 32;
  image.at<uchar>(1, 1) = 255;
  HcRgbDescriptor hc_rgb;
  const Matrix descriptors = hc_rgb.describe({image});
  ASSERT_EQ(descriptors.cols(), 8);
  EXPECT_FLOAT_EQ(descriptors(0, 0), 0.5f);
  EXPECT_FLOAT_EQ(descriptors(0, 1), 0.25f);
  EXPECT_FLOAT_EQ(descriptors(0, 7), 0.25f);
  EXPECT_FLOAT_EQ(descriptors.sum(), 1.0f);
}

TEST(HcRgb, RejectsMixedChannelCounts) {
  HcRgbDescriptor hc_rgb;
  const cv::Mat colour(2, 2, CV_8UC3, cv::Scalar::all(0));
  const cv::Mat gray(2, 2, CV_8UC1, cv::Scalar::all(0));
  expect_throw_with<std::invalid_argument>([&] { hc_rgb.describe({colour, gray}); }, "image 1");
}

TEST(Hog, MatchesOpenCvHogOnTheResizedGrayImage) {
  const cv::Mat image = gradient_image(50, 70);
  HogDescriptor hog(64);
  const Matrix descriptors = hog.describe({image});
  const cv::HOGDescriptor reference(cv::Size(64, 64), cv::Size(16, 16), cv::Size(8, 8), cv::Size(8, 8), 9);
  ASSERT_EQ(descriptors.cols(), static_cast<Eigen::Index>(reference.getDescriptorSize()));
  EXPECT_EQ(descriptors.cols(), 7 * 7 * 4 * 9);  // 7x7 blocks of 2x2 cells with 9 bins

  cv::Mat gray;
  cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  cv::Mat resized;
  cv::resize(gray, resized, cv::Size(64, 64), 0, 0, cv::INTER_AREA);
  std::vector<float> expected;
  reference.compute(resized, expected);
  ASSERT_EQ(expected.size(), static_cast<std::size_t>(descriptors.cols()));
  for (std::size_t i = 0; i < expected.size(); ++i) EXPECT_FLOAT_EQ(descriptors(0, i), expected[i]);
}

TEST(Hog, RejectsInvalidSides) {
  EXPECT_THROW(HogDescriptor(8), std::invalid_argument);
  EXPECT_THROW(HogDescriptor(60), std::invalid_argument);
  EXPECT_NO_THROW(HogDescriptor(16));
}

TEST(Factory, BuildsEveryKindWithDefaults) {
  EXPECT_EQ(descriptor_kinds(), (std::vector<std::string>{"raw", "hc_rgb", "hog", "bow_orb", "mobilenet_v2",
                                                           "resnet50", "vgg16"}));
  EXPECT_EQ(make_descriptor({"raw", 0, {}})->name(), "raw");
  EXPECT_EQ(make_descriptor({"hc_rgb", 32, {}})->name(), "hc_rgb");
  const auto hog = make_descriptor({"hog", 0, {}});
  EXPECT_EQ(hog->name(), "hog");
  EXPECT_EQ(hog->describe({gradient_image(30, 30)}).cols(), 7 * 7 * 4 * 9);  // default side 64
  EXPECT_EQ(make_descriptor({"raw", 4, {}})->describe({gradient_image(9, 9)}).cols(), 4 * 4 * 3);
}

TEST(Factory, RejectsUnknownKindListingValidOnes) {
  expect_throw_with<std::invalid_argument>([] { make_descriptor({"sift", 0, {}}); },
                                           "raw, hc_rgb, hog, bow_orb");
}

TEST(Factory, BowOrbNeedsAVocabulary) {
  expect_throw_with<std::invalid_argument>([] { make_descriptor({"bow_orb", 0, {}}); }, "vocabulary");
}

}  // namespace
}  // namespace ile::descriptors
