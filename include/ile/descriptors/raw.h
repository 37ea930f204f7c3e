#pragma once
#include "ile/descriptors/descriptor.h"

namespace ile::descriptors {

// Pixels scaled to [0,1] and flattened row by row, channels interleaved as stored. `side` > 0 resizes to
// side x side first; with side 0 every image must have the size of the first one.
class RawDescriptor : public Descriptor {
 public:
  explicit RawDescriptor(int side = 0) : side_(side) {}
  std::string name() const override { return "raw"; }
  Matrix describe(const std::vector<cv::Mat>& images) override;

 private:
  int side_;
};

}  // namespace ile::descriptors
