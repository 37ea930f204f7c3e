#include "ile/encoders/preprocess.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <torch/torch.h>

using ile::encoders::kImageNetMean;
using ile::encoders::kImageNetStd;
using ile::encoders::to_input_batch;

TEST(Preprocess, NormalisesRgbInImageNetOrder) {
  const cv::Mat bgr(2, 2, CV_8UC3, cv::Scalar(0, 128, 255));  // B = 0, G = 128, R = 255
  const at::Tensor batch = to_input_batch({bgr}, 2);
  ASSERT_EQ(batch.sizes(), (std::vector<int64_t>{1, 3, 2, 2}));
  EXPECT_NEAR(batch[0][0][1][1].item<float>(), (1.0f - kImageNetMean[0]) / kImageNetStd[0], 1e-5);
  EXPECT_NEAR(batch[0][1][0][0].item<float>(), (128 / 255.0f - kImageNetMean[1]) / kImageNetStd[1], 1e-5);
  EXPECT_NEAR(batch[0][2][0][1].item<float>(), (0.0f - kImageNetMean[2]) / kImageNetStd[2], 1e-5);
}

TEST(Preprocess, ReplicatesGrayAndResizes) {
  const cv::Mat gray(28, 28, CV_8UC1, cv::Scalar(51));
  const at::Tensor batch = to_input_batch({gray, gray}, 32);
  ASSERT_EQ(batch.sizes(), (std::vector<int64_t>{2, 3, 32, 32}));
  for (int c = 0; c < 3; ++c)
    EXPECT_NEAR(batch[1][c][31][0].item<float>(), (0.2f - kImageNetMean[c]) / kImageNetStd[c], 1e-5);
}

TEST(Preprocess, ChannelsLastIsOnlyALayout) {
  cv::Mat image(5, 7, CV_8UC3);
  cv::randu(image, 0, 255);
  const at::Tensor last = to_input_batch({image}, 8, true);
  const at::Tensor first = to_input_batch({image}, 8, false);
  EXPECT_TRUE(last.is_contiguous(at::MemoryFormat::ChannelsLast));
  EXPECT_TRUE(first.is_contiguous());
  EXPECT_TRUE(torch::equal(last, first));
}

TEST(Preprocess, RejectsBadInput) {
  EXPECT_THROW(to_input_batch({cv::Mat()}, 8), std::invalid_argument);
  EXPECT_THROW(to_input_batch({cv::Mat(2, 2, CV_16UC1)}, 8), std::invalid_argument);
  EXPECT_THROW(to_input_batch({cv::Mat(2, 2, CV_8UC1)}, 0), std::invalid_argument);
}
