#pragma once
#include <opencv2/core/mat.hpp>

#include <cstddef>
#include <cstdint>

namespace ile::cli {

// A BGR view of `label`'s object (its colour and shape fixed by the label and seed) on a random background with
// noise: synthetic data for benchmarks, whose accuracy means nothing.
cv::Mat synthetic_view(int label, std::size_t index, int side, std::uint64_t seed);

}  // namespace ile::cli
