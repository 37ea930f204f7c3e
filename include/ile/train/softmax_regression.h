#pragma once
#include "ile/descriptors/descriptor.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/finetuner.h"

#include <torch/nn/modules/linear.h>

#include <vector>

namespace ile::train {

// The incremental softmax-regression baseline of thesis Ch. 6/7: a linear classifier on fixed descriptors,
// grown as labels appear (old rows kept) and trained by SGD on each new batch only, as it arrives. Uses
// FinetuneConfig's head_epochs, head_lr, batch_size, momentum, weight_decay and seed.
// As a memory::Classifier it keeps no views: add() trains on the batch and returns every view id.
class SoftmaxRegression : public memory::Classifier {
 public:
  explicit SoftmaxRegression(FinetuneConfig config);

  std::vector<std::uint64_t> add(const memory::MatrixRef& descriptors, const std::vector<int>& labels,
                                 const std::vector<std::uint64_t>& view_ids) override;
  // label = argmax, confidence = its softmax probability, distance 0; unknown before anything was learned.
  std::vector<memory::Prediction> predict(const memory::MatrixRef& descriptors) const override;
  int64_t parameter_count() const;

 private:
  FinetuneConfig config_;
  torch::nn::Linear classifier_{nullptr};
  std::uint64_t epochs_run_ = 0;
};

}  // namespace ile::train
