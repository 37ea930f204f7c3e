#pragma once
#include <opencv2/core/mat.hpp>

namespace ile::vision {

// Resizes to side x side with area interpolation when shrinking and linear when enlarging; side 0 keeps it.
cv::Mat resize_square(const cv::Mat& image, int side);

// Converts a BGR or BGRA image to gray; a gray image is returned as it is.
cv::Mat to_gray(const cv::Mat& image);

}  // namespace ile::vision
