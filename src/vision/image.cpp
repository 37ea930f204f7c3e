#include "ile/vision/image.h"

#include <opencv2/imgproc.hpp>

#include <stdexcept>
#include <string>

namespace ile::vision {

cv::Mat resize_square(const cv::Mat& image, int side) {
  if (side < 0) throw std::invalid_argument("resize_square: negative side " + std::to_string(side));
  if (side == 0 || (image.rows == side && image.cols == side)) return image;
  // Area interpolation averages the source pixels, which avoids aliasing as soon as one axis shrinks;
  // linear interpolation gives smoother results when both axes grow.
  const bool shrinks = side < image.rows || side < image.cols;
  cv::Mat resized;
  cv::resize(image, resized, cv::Size(side, side), 0, 0, shrinks ? cv::INTER_AREA : cv::INTER_LINEAR);
  return resized;
}

cv::Mat to_gray(const cv::Mat& image) {
  switch (image.channels()) {
    case 1:
      return image;
    case 3: {
      cv::Mat gray;
      cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
      return gray;
    }
    case 4: {
      cv::Mat gray;
      cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
      return gray;
    }
    default:
      throw std::invalid_argument("to_gray: expected 1, 3 or 4 channels, got " +
                                  std::to_string(image.channels()));
  }
}

}  // namespace ile::vision
