#pragma once
#include <Eigen/Core>
#include <opencv2/core/mat.hpp>

#include <string>
#include <vector>

namespace ile::descriptors {

// Row-major so that row i is the descriptor of image i, contiguous, as the memory stores centroids.
using Matrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Turns views into fixed-length vectors. Static descriptors never change; a trainable encoder implements
// the same interface and reports `version()` bumps after each finetune so callers know to re-describe.
class Descriptor {
 public:
  virtual ~Descriptor() = default;
  virtual std::string name() const = 0;
  // One line for logs and results: the kind and what it was built from.
  virtual std::string summary() const { return name(); }
  // Describes a batch of uint8 images (1 or 3 channels, BGR); one row per image.
  virtual Matrix describe(const std::vector<cv::Mat>& images) = 0;
  // Changes whenever the same image would get a different descriptor.
  virtual int version() const { return 0; }
};

}  // namespace ile::descriptors
