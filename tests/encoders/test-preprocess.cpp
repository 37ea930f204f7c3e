#include "ile/encoders/preprocess.h"
#include "ile/vision/image.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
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

// It resizes before it converts colour (a camera frame is converted at the input's size): the same input as
// converting first, to the bit, for every channel count and for shrinking by whole and by fractional factors,
// growing, and both at once.
TEST(Preprocess, ResizingBeforeConvertingEqualsConvertingFirst) {
  for (const int type : {CV_8UC1, CV_8UC3, CV_8UC4})
    for (const auto& [size, side] : {std::pair{cv::Size(640, 480), 32}, {cv::Size(70, 100), 64},
                                     {cv::Size(24, 20), 32}, {cv::Size(20, 300), 64}}) {
      cv::Mat image(size, type);
      cv::randu(image, 0, 255);
      const int to_rgb = type == CV_8UC1 ? cv::COLOR_GRAY2RGB : type == CV_8UC3 ? cv::COLOR_BGR2RGB : cv::COLOR_BGRA2RGB;
      cv::Mat rgb, converted_first;
      cv::cvtColor(image, rgb, to_rgb);
      cv::cvtColor(ile::vision::resize_square(rgb, side), converted_first, cv::COLOR_RGB2BGR);
      EXPECT_TRUE(torch::equal(to_input_batch({image}, side), to_input_batch({converted_first}, side)))
          << image.channels() << " channel(s), " << size << " to " << side;
    }
}

TEST(Preprocess, RejectsBadInput) {
  EXPECT_THROW(to_input_batch({cv::Mat()}, 8), std::invalid_argument);
  EXPECT_THROW(to_input_batch({cv::Mat(2, 2, CV_16UC1)}, 8), std::invalid_argument);
  EXPECT_THROW(to_input_batch({cv::Mat(2, 2, CV_8UC1)}, 0), std::invalid_argument);
}
