#pragma once
#include <torch/nn/cloneable.h>
#include <torch/nn/pimpl.h>

#include <functional>
#include <iosfwd>

namespace ile::encoders {

// Sums a small tensor of per-channel statistics over the ranks that share a minibatch, in place; every rank
// calls it in the same order (one call per layer in forward, one in backward).
using StatisticsReducer = std::function<void(torch::Tensor&)>;

// torch::nn::BatchNorm2d's computation, parameters, buffers and names (affine, tracking running statistics,
// momentum 0.1, eps 1e-5, as torchvision builds it), which in training, while a reducer is set, normalises with
// the statistics of the whole minibatch that ranks split: SyncBatchNorm. Per-rank statistics would make a run's
// results depend on the number of ranks. Without a reducer it computes exactly what BatchNorm2d computes; with
// one, forward and backward each run LibTorch's fused batch-norm kernels and one reduction of 2C+1 or 2C values.
class SyncableBatchNorm2dImpl : public torch::nn::Cloneable<SyncableBatchNorm2dImpl> {
 public:
  explicit SyncableBatchNorm2dImpl(int64_t features);
  void reset() override;
  torch::Tensor forward(const torch::Tensor& input);
  void pretty_print(std::ostream& stream) const override;
  void set_reducer(const StatisticsReducer* reducer) { reducer_ = reducer; }

  static constexpr double kMomentum = 0.1;
  static constexpr double kEps = 1e-5;
  int64_t features;
  torch::Tensor weight, bias, running_mean, running_var, num_batches_tracked;

 private:
  const StatisticsReducer* reducer_ = nullptr;
};

TORCH_MODULE(SyncableBatchNorm2d);

}  // namespace ile::encoders
