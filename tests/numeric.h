#pragma once
#include <ATen/ATen.h>
#include <gtest/gtest.h>

#include <sstream>

namespace ile::testing {

// Tensors equal up to float rounding. oneDNN sums in an order that depends on the CPU's ISA (AVX2 or AVX-512)
// and the memory layout, so results differ by a few ulps of the largest terms summed, not of each element:
// the tolerance scales with the largest magnitude of `expected`, never with each element (a small element of
// a large tensor carries the rounding of its large neighbours).
inline ::testing::AssertionResult equal_up_to_rounding(const at::Tensor& actual, const at::Tensor& expected,
                                                        double relative_tolerance = 1e-4) {
  if (actual.sizes() != expected.sizes()) {
    std::ostringstream message;
    message << "shapes differ: " << actual.sizes() << " against " << expected.sizes();
    return ::testing::AssertionFailure() << message.str();
  }
  const double scale = expected.abs().max().item<double>();
  const double difference = (actual - expected).abs().max().item<double>();
  if (difference <= relative_tolerance * scale) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "max |difference| " << difference << " exceeds " << relative_tolerance
                                       << " x max |expected| " << scale;
}

}  // namespace ile::testing
