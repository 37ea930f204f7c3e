#include "ile/encoders/batch_norm.h"

#include <torch/torch.h>

#include <ostream>

namespace ile::encoders {

SyncableBatchNorm2dImpl::SyncableBatchNorm2dImpl(int64_t features) : features(features) { reset(); }

void SyncableBatchNorm2dImpl::reset() {
  // In BatchNorm2d's order, so that state dicts, checkpoints and weight files line up name for name.
  weight = register_parameter("weight", torch::ones({features}));
  bias = register_parameter("bias", torch::zeros({features}));
  running_mean = register_buffer("running_mean", torch::zeros({features}));
  running_var = register_buffer("running_var", torch::ones({features}));
  num_batches_tracked = register_buffer("num_batches_tracked", torch::tensor(0, torch::kLong));
}

void SyncableBatchNorm2dImpl::pretty_print(std::ostream& stream) const {
  stream << "ile::encoders::SyncableBatchNorm2d(" << features << ")";
}

torch::Tensor SyncableBatchNorm2dImpl::forward(const torch::Tensor& input) {
  if (is_training()) {
    torch::NoGradGuard no_grad;
    num_batches_tracked.add_(1);
  }
  if (reducer_ == nullptr || !is_training())
    return torch::batch_norm(input, weight, bias, running_mean, running_var, is_training(), kMomentum, kEps,
                             /*cudnn_enabled=*/true);
  // One collective per layer: the per-channel sums of x and x^2 and the element count, summed over ranks.
  const torch::Tensor local = torch::cat({input.sum({0, 2, 3}), (input * input).sum({0, 2, 3}),
                                          torch::full({1}, static_cast<double>(input.numel() / features),
                                                      input.options())});
  const torch::Tensor total = (*reducer_)(local);
  const torch::Tensor count = total.slice(0, 2 * features).detach();
  const torch::Tensor mean = total.slice(0, 0, features) / count;
  const torch::Tensor variance = total.slice(0, features, 2 * features) / count - mean * mean;
  {
    torch::NoGradGuard no_grad;
    running_mean.mul_(1 - kMomentum).add_(mean.detach(), kMomentum);
    // The running variance is unbiased, as BatchNorm2d's.
    running_var.mul_(1 - kMomentum).add_(variance.detach() * count / (count - 1), kMomentum);
  }
  const torch::Tensor scale = weight * torch::rsqrt(variance + kEps);
  return input * scale.view({1, -1, 1, 1}) + (bias - mean * scale).view({1, -1, 1, 1});
}

}  // namespace ile::encoders
