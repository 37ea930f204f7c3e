#pragma once
#include <opencv2/core/mat.hpp>

#include <vector>

namespace ile::train {

// The retraining seam of thesis Ch. 8: after each batch the learner hands it every stored view with its label;
// it returns true when the descriptor changed, and the learner then re-describes every stored view.
class EncoderUpdater {
 public:
  virtual ~EncoderUpdater() = default;
  virtual bool update(const std::vector<cv::Mat>& views, const std::vector<int>& labels) = 0;
};

}  // namespace ile::train
