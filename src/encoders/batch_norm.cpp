#include "ile/encoders/batch_norm.h"

#include <torch/torch.h>

#include <ostream>

namespace ile::encoders {

namespace {

// Batch normalisation with the statistics of a minibatch that ranks split, on LibTorch's fused CPU kernels.
// Forward: the slice's per-channel mean and variance (batch_norm_update_stats), one reduction of their sums, then
// the affine with those global statistics (native_batch_norm in evaluation mode). Backward: the slice's sum(dy)
// and sum(dy * x_hat) (native_batch_norm_backward in evaluation mode, which also gives the weight and bias
// gradients of this slice), one reduction of them, then
//   dx = w / sigma * (dy - sum(dy) / n - x_hat * sum(dy * x_hat) / n)
// over the whole minibatch's n, as the native batch-norm kernel with other weights plus one fused multiply-add.
struct SyncBatchNormFunction : torch::autograd::Function<SyncBatchNormFunction> {
  static at::Tensor forward(torch::autograd::AutogradContext* context, const at::Tensor& input,
                            const at::Tensor& weight, const at::Tensor& bias, at::Tensor running_mean,
                            at::Tensor running_var, const StatisticsReducer* reducer) {
    const int64_t channels = input.size(1);
    const auto [local_mean, local_var] = at::batch_norm_update_stats(input, {}, {}, 0.0);
    // Sums in double: the variance comes from sum(x^2) / n - mean^2, which float would round away.
    const at::Tensor mean = local_mean.to(at::kDouble), var = local_var.to(at::kDouble);
    const double count = static_cast<double>(input.numel() / channels);
    at::Tensor sums = at::cat({mean * count, (var + mean * mean) * count, at::full({1}, count, mean.options())});
    (*reducer)(sums);
    const double total = sums[2 * channels].item<double>();
    const at::Tensor global_mean = sums.slice(0, 0, channels) / total;
    const at::Tensor global_var = (sums.slice(0, channels, 2 * channels) / total - global_mean * global_mean).clamp_min(0);
    running_mean.mul_(1 - SyncableBatchNorm2dImpl::kMomentum)
        .add_(global_mean.to(running_mean.scalar_type()), SyncableBatchNorm2dImpl::kMomentum);
    // The running variance is unbiased, as BatchNorm2d's.
    running_var.mul_(1 - SyncableBatchNorm2dImpl::kMomentum)
        .add_((global_var * (total / (total - 1))).to(running_var.scalar_type()), SyncableBatchNorm2dImpl::kMomentum);
    const at::Tensor mean_f = global_mean.to(input.scalar_type()), var_f = global_var.to(input.scalar_type());
    context->save_for_backward({input, weight, mean_f, var_f});
    context->saved_data["reducer"] = reinterpret_cast<int64_t>(reducer);
    context->saved_data["count"] = total;
    return std::get<0>(at::native_batch_norm(input, weight, bias, mean_f, var_f, /*training=*/false, 0.0,
                                             SyncableBatchNorm2dImpl::kEps));
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* context,
                                                 torch::autograd::variable_list gradients) {
    const torch::autograd::variable_list saved = context->get_saved_variables();
    const at::Tensor &input = saved[0], &weight = saved[1], &mean = saved[2], &var = saved[3];
    const auto* reducer = reinterpret_cast<const StatisticsReducer*>(context->saved_data["reducer"].toInt());
    const double count = context->saved_data["count"].toDouble();
    const at::Tensor grad_output = gradients[0].contiguous(input.suggest_memory_format());
    const int64_t channels = input.size(1);
    // This slice's sum(dy * x_hat) and sum(dy): also the weight's and the bias's gradients of this slice, which
    // the gradient all-reduce sums over ranks as every other parameter's.
    const auto [unused, grad_weight, grad_bias] =
        at::native_batch_norm_backward(grad_output, input, weight, mean, var, {}, {}, /*train=*/false,
                                       SyncableBatchNorm2dImpl::kEps, {false, true, true});
    at::Tensor sums = at::cat({grad_bias, grad_weight});
    (*reducer)(sums);
    const at::Tensor scale = weight * at::rsqrt(var + SyncableBatchNorm2dImpl::kEps);  // w / sigma
    // -w / sigma * (x_hat * sum(dy * x_hat) / n + sum(dy) / n), then + w / sigma * dy.
    at::Tensor grad_input = std::get<0>(at::native_batch_norm(
        input, -scale * sums.slice(0, channels, 2 * channels) / count, -scale * sums.slice(0, 0, channels) / count,
        mean, var, /*training=*/false, 0.0, SyncableBatchNorm2dImpl::kEps));
    grad_input.addcmul_(grad_output, scale.view({1, -1, 1, 1}));
    return {grad_input, grad_weight, grad_bias, at::Tensor(), at::Tensor(), at::Tensor()};
  }
};

}  // namespace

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
  return SyncBatchNormFunction::apply(input, weight, bias, running_mean, running_var, reducer_);
}

}  // namespace ile::encoders
