#pragma once
#include "ile/descriptors/descriptor.h"

namespace ile::descriptors {

// OpenCV HOG (16 px blocks, 8 px stride and cells, 9 bins) on the gray patch resized to side x side.
class HogDescriptor : public Descriptor {
 public:
  static constexpr int kDefaultSide = 64;
  explicit HogDescriptor(int side = kDefaultSide);  // side: a multiple of 8, at least 16
  std::string name() const override { return "hog"; }
  Matrix describe(const std::vector<cv::Mat>& images) override;

 private:
  int side_;
};

}  // namespace ile::descriptors
