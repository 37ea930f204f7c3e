#include "ile/encoders/mobilenet_v2.h"

#include "inference_graph.h"
#include "ile/encoders/batch_norm.h"

#include <torch/torch.h>

namespace ile::encoders {
namespace {

constexpr int64_t kStemChannels = 32;

// ReLU6 clamped in place, its gradient taken from the clamped output. LibTorch's hardtanh_ computes the same
// numbers but clamps into a temporary and copies it back, one more pass over every activation: about 6 % of a
// MobileNetV2 training step here (aten::copy_ in scripts/profile_step.py).
struct InplaceRelu6 : torch::autograd::Function<InplaceRelu6> {
  static torch::Tensor forward(torch::autograd::AutogradContext* context, torch::Tensor x) {
    x.clamp_(0, 6);
    context->mark_dirty({x});
    context->save_for_backward({x});
    return x;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* context,
                                                 torch::autograd::variable_list output_grads) {
    return {torch::hardtanh_backward(output_grads[0], context->get_saved_variables()[0], 0, 6)};
  }
};

class Relu6Impl : public torch::nn::Module {
 public:
  torch::Tensor forward(torch::Tensor x) { return InplaceRelu6::apply(x); }
};

TORCH_MODULE(Relu6);

// Conv2dNormActivation of torchvision: children "0" conv (no bias), "1" batch norm, "2" ReLU6.
class ConvBnRelu6Impl : public torch::nn::SequentialImpl {
 public:
  ConvBnRelu6Impl(int64_t in_channels, int64_t out_channels, int64_t kernel_size, int64_t stride = 1,
                  int64_t groups = 1) {
    push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(in_channels, out_channels, kernel_size)
                                    .stride(stride)
                                    .padding((kernel_size - 1) / 2)
                                    .groups(groups)
                                    .bias(false)));
    push_back(SyncableBatchNorm2d(out_channels));
    push_back(Relu6());
  }

  // Sequential's forward is a template, which a parent Sequential cannot hold.
  torch::Tensor forward(torch::Tensor x) { return torch::nn::SequentialImpl::forward(x); }
};

TORCH_MODULE(ConvBnRelu6);

// Expands 1x1 (unless expand_ratio is 1), filters depthwise 3x3, projects linearly 1x1; children named as
// torchvision's `conv` Sequential.
class InvertedResidualImpl : public torch::nn::Module {
 public:
  InvertedResidualImpl(int64_t in_channels, int64_t out_channels, int64_t stride, int64_t expand_ratio)
      : use_residual_(stride == 1 && in_channels == out_channels) {
    const int64_t hidden = in_channels * expand_ratio;
    if (expand_ratio != 1) conv_->push_back(ConvBnRelu6(in_channels, hidden, 1));
    conv_->push_back(ConvBnRelu6(hidden, hidden, 3, stride, hidden));
    conv_->push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(hidden, out_channels, 1).bias(false)));
    conv_->push_back(SyncableBatchNorm2d(out_channels));
    register_module("conv", conv_);
  }

  torch::Tensor forward(torch::Tensor x) { return use_residual_ ? x + conv_->forward(x) : conv_->forward(x); }

  bool use_residual_;
  torch::nn::Sequential conv_;
};

TORCH_MODULE(InvertedResidual);

struct BlockSetting {
  int64_t expand_ratio;
  int64_t channels;
  int64_t repeats;
  int64_t stride;  // of the first block of the group
};

constexpr BlockSetting kBlockSettings[] = {
    {1, 16, 1, 1}, {6, 24, 2, 2}, {6, 32, 3, 2}, {6, 64, 4, 2}, {6, 96, 3, 1}, {6, 160, 3, 2}, {6, 320, 1, 1},
};

}  // namespace

MobileNetV2Impl::MobileNetV2Impl(int64_t num_classes) : classifier(std::make_shared<torch::nn::Module>()) {
  features->push_back(ConvBnRelu6(3, kStemChannels, 3, 2));
  int64_t channels = kStemChannels;
  for (const BlockSetting& setting : kBlockSettings) {
    for (int64_t i = 0; i < setting.repeats; ++i) {
      features->push_back(
          InvertedResidual(channels, setting.channels, i == 0 ? setting.stride : 1, setting.expand_ratio));
      channels = setting.channels;
    }
  }
  features->push_back(ConvBnRelu6(channels, kLastChannels, 1));
  register_module("features", features);
  register_module("classifier", classifier);
  set_head(*classifier, "1", torch::nn::Linear(kLastChannels, num_classes));

  // In torchvision's order (pre-order over modules), so the same seed draws the same weights.
  torch::NoGradGuard no_grad;
  for (const auto& module : modules(/*include_self=*/false)) {
    if (auto* conv = module->as<torch::nn::Conv2d>()) {
      torch::nn::init::kaiming_normal_(conv->weight, 0, torch::kFanOut);
    } else if (auto* norm = module->as<SyncableBatchNorm2d>()) {
      torch::nn::init::ones_(norm->weight);
      torch::nn::init::zeros_(norm->bias);
    } else if (auto* linear = module->as<torch::nn::Linear>()) {
      init_head_rows(linear->weight, linear->bias);
    }
  }
}

torch::Tensor MobileNetV2Impl::head_input(const torch::Tensor& images) {
  check_images(images);
  return torch::adaptive_avg_pool2d(features->forward(images), {1, 1}).flatten(1);
}

std::function<torch::Tensor(const torch::Tensor&)> MobileNetV2Impl::optimized_embedding() const {
  InferenceGraph graph;
  // Module::as, not Sequential::ptr<T>, which needs a forward() that BatchNorm's base hides.
  const auto conv_norm = [&](const torch::nn::SequentialImpl& layers, std::size_t conv, InferenceGraph::Value x) {
    return graph.batch_norm(graph.conv(x, *layers.ptr(conv)->as<torch::nn::Conv2dImpl>()),
                            *layers.ptr(conv + 1)->as<SyncableBatchNorm2dImpl>());
  };
  const auto conv_norm_relu6 = [&](const torch::nn::SequentialImpl& layers, InferenceGraph::Value x) {
    return graph.hardtanh(conv_norm(layers, 0, x), 0, 6);
  };
  InferenceGraph::Value x = InferenceGraph::input();
  for (const auto& child : features->children()) {
    if (const auto* stem = child->as<ConvBnRelu6Impl>()) {
      x = conv_norm_relu6(*stem, x);
      continue;
    }
    const auto& block = *child->as<InvertedResidualImpl>();
    const torch::nn::SequentialImpl& layers = *block.conv_;
    const std::size_t activated = layers.size() - 2;  // ConvBnRelu6 blocks, then the linear 1x1 conv and its norm
    InferenceGraph::Value y = x;
    for (std::size_t i = 0; i < activated; ++i) y = conv_norm_relu6(*layers.ptr(i)->as<ConvBnRelu6Impl>(), y);
    y = conv_norm(layers, activated, y);
    x = block.use_residual_ ? graph.add(x, y) : y;
  }
  return checking_images(graph.build(graph.pooled(x)));
}

void MobileNetV2Impl::init_head_rows(torch::Tensor weight, torch::Tensor bias) {
  torch::NoGradGuard no_grad;
  weight.normal_(0, 0.01, generator());
  bias.zero_();
}

}  // namespace ile::encoders
