#include "ile/descriptors/hog.h"

#include "ile/vision/image.h"

#include <opencv2/objdetect.hpp>

#include <stdexcept>
#include <string>

namespace ile::descriptors {
namespace {

constexpr int kCellSide = 8;
constexpr int kBlockSide = 16;
constexpr int kBins = 9;

cv::HOGDescriptor make_hog(int side) {
  return cv::HOGDescriptor(cv::Size(side, side), cv::Size(kBlockSide, kBlockSide),
                           cv::Size(kCellSide, kCellSide), cv::Size(kCellSide, kCellSide), kBins);
}

}  // namespace

HogDescriptor::HogDescriptor(int side) : side_(side) {
  // The window must hold at least one block and advance by whole block strides (one cell).
  if (side < kBlockSide || side % kCellSide != 0) {
    throw std::invalid_argument("hog descriptor: side must be a multiple of " + std::to_string(kCellSide) +
                                " and at least " + std::to_string(kBlockSide) + ", got " +
                                std::to_string(side));
  }
}

Matrix HogDescriptor::describe(const std::vector<cv::Mat>& images) {
  const cv::HOGDescriptor hog = make_hog(side_);
  Matrix descriptors(static_cast<Eigen::Index>(images.size()),
                     static_cast<Eigen::Index>(hog.getDescriptorSize()));
  std::vector<float> values;
  for (std::size_t i = 0; i < images.size(); ++i) {
    hog.compute(vision::resize_square(vision::to_gray(images[i]), side_), values);
    descriptors.row(static_cast<Eigen::Index>(i)) =
        Eigen::Map<const Eigen::RowVectorXf>(values.data(), static_cast<Eigen::Index>(values.size()));
  }
  return descriptors;
}

}  // namespace ile::descriptors
