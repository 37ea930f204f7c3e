#include "ile/descriptors/raw.h"

#include "ile/vision/image.h"

#include <cstdint>
#include <stdexcept>
#include <string>

namespace ile::descriptors {
namespace {

std::string shape_of(const cv::Mat& image) {
  return std::to_string(image.cols) + "x" + std::to_string(image.rows) + "x" +
         std::to_string(image.channels());
}

}  // namespace

Matrix RawDescriptor::describe(const std::vector<cv::Mat>& images) {
  if (images.empty()) return Matrix(0, 0);
  std::vector<cv::Mat> resized;
  resized.reserve(images.size());
  for (const cv::Mat& image : images) resized.push_back(vision::resize_square(image, side_));

  const cv::Mat& first = resized.front();
  const int row_values = first.cols * first.channels();
  Matrix descriptors(static_cast<Eigen::Index>(resized.size()), first.rows * row_values);
  for (std::size_t i = 0; i < resized.size(); ++i) {
    const cv::Mat& image = resized[i];
    if (image.depth() != CV_8U) {
      throw std::invalid_argument("raw descriptor: image " + std::to_string(i) + " is not 8-bit");
    }
    // Every row must have the same length so that distances between descriptors are meaningful.
    if (image.size() != first.size() || image.channels() != first.channels()) {
      throw std::invalid_argument("raw descriptor: image " + std::to_string(i) + " is " + shape_of(image) +
                                  " but image 0 is " + shape_of(first) +
                                  "; set a size to resize every image");
    }
    float* out = descriptors.row(static_cast<Eigen::Index>(i)).data();
    for (int r = 0; r < image.rows; ++r) {
      const std::uint8_t* pixels = image.ptr<std::uint8_t>(r);
      for (int v = 0; v < row_values; ++v) *out++ = pixels[v] / 255.0f;
    }
  }
  return descriptors;
}

}  // namespace ile::descriptors
