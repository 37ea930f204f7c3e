#pragma once
#include "ile/descriptors/descriptor.h"

namespace ile::descriptors {

// Thesis eq. 6.2: HC_RGB = [H_r H_g H_b], three 8-bin histograms each normalized to sum 1 (R, G, B order).
// A gray image gives one 8-bin histogram. All images of one call must have the same channel count.
class HcRgbDescriptor : public Descriptor {
 public:
  static constexpr int kBins = 8;
  std::string name() const override { return "hc_rgb"; }
  Matrix describe(const std::vector<cv::Mat>& images) override;
};

}  // namespace ile::descriptors
