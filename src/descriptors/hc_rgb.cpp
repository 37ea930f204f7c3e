#include "ile/descriptors/hc_rgb.h"

#include <cstdint>
#include <stdexcept>
#include <string>

namespace ile::descriptors {
namespace {

// 8 bins over [0, 256) are 32 values wide.
constexpr int kBinShift = 5;
static_assert((256 >> kBinShift) == HcRgbDescriptor::kBins);

}  // namespace

Matrix HcRgbDescriptor::describe(const std::vector<cv::Mat>& images) {
  if (images.empty()) return Matrix(0, 0);
  const int channels = images.front().channels();
  if (channels != 1 && channels != 3) {
    throw std::invalid_argument("hc_rgb descriptor: expected 1 or 3 channels, image 0 has " +
                                std::to_string(channels));
  }
  Matrix descriptors = Matrix::Zero(static_cast<Eigen::Index>(images.size()), channels * kBins);
  for (std::size_t i = 0; i < images.size(); ++i) {
    const cv::Mat& image = images[i];
    if (image.channels() != channels) {
      throw std::invalid_argument("hc_rgb descriptor: image " + std::to_string(i) + " has " +
                                  std::to_string(image.channels()) + " channels but image 0 has " +
                                  std::to_string(channels));
    }
    if (image.empty() || image.depth() != CV_8U) {
      throw std::invalid_argument("hc_rgb descriptor: image " + std::to_string(i) + " is empty or not 8-bit");
    }
    const auto row = static_cast<Eigen::Index>(i);
    float* histograms = descriptors.row(row).data();
    for (int r = 0; r < image.rows; ++r) {
      const std::uint8_t* pixels = image.ptr<std::uint8_t>(r);
      for (int c = 0; c < image.cols; ++c) {
        for (int k = 0; k < channels; ++k) {
          // OpenCV stores B, G, R; the thesis orders the histograms R, G, B.
          const int histogram = channels - 1 - k;
          histograms[histogram * kBins + (pixels[c * channels + k] >> kBinShift)] += 1.0f;
        }
      }
    }
    // Counting first and dividing once keeps each histogram's sum at 1 up to a single rounding.
    descriptors.row(row) /= static_cast<float>(image.total());
  }
  return descriptors;
}

}  // namespace ile::descriptors
