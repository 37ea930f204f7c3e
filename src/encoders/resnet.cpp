#include "ile/encoders/resnet.h"

#include "inference_graph.h"

#include <torch/torch.h>

#include <cmath>

namespace ile::encoders {
namespace {

constexpr int64_t kExpansion = 4;  // a Bottleneck outputs 4x its width

torch::nn::Conv2d conv_no_bias(int64_t in_channels, int64_t out_channels, int64_t kernel_size,
                               int64_t stride) {
  return torch::nn::Conv2d(torch::nn::Conv2dOptions(in_channels, out_channels, kernel_size)
                               .stride(stride)
                               .padding(kernel_size / 2)
                               .bias(false));
}

class BottleneckImpl : public torch::nn::Module {
 public:
  // `downsample` (conv 1x1 + batch norm, or null) is built by the caller before the block, as torchvision
  // does, so that the same seed draws the same weights.
  BottleneckImpl(int64_t in_channels, int64_t width, int64_t stride, torch::nn::Sequential downsample)
      : conv1_(register_module("conv1", conv_no_bias(in_channels, width, 1, 1))),
        bn1_(register_module("bn1", SyncableBatchNorm2d(width))),
        conv2_(register_module("conv2", conv_no_bias(width, width, 3, stride))),
        bn2_(register_module("bn2", SyncableBatchNorm2d(width))),
        conv3_(register_module("conv3", conv_no_bias(width, width * kExpansion, 1, 1))),
        bn3_(register_module("bn3", SyncableBatchNorm2d(width * kExpansion))),
        downsample_(std::move(downsample)) {
    if (downsample_) register_module("downsample", downsample_);
  }

  torch::Tensor forward(torch::Tensor x) {
    torch::Tensor out = bn1_->forward(conv1_->forward(x)).relu_();
    out = bn2_->forward(conv2_->forward(out)).relu_();
    out = bn3_->forward(conv3_->forward(out));
    out += downsample_ ? downsample_->forward(x) : x;
    return out.relu_();
  }

  // The same computation in eval mode, written into `graph`.
  InferenceGraph::Value append_to(InferenceGraph& graph, InferenceGraph::Value x) const {
    InferenceGraph::Value out = graph.relu(graph.batch_norm(graph.conv(x, *conv1_), *bn1_));
    out = graph.relu(graph.batch_norm(graph.conv(out, *conv2_), *bn2_));
    out = graph.batch_norm(graph.conv(out, *conv3_), *bn3_);
    const InferenceGraph::Value identity =
        downsample_ ? graph.batch_norm(graph.conv(x, *downsample_->ptr(0)->as<torch::nn::Conv2dImpl>()),
                                       *downsample_->ptr(1)->as<SyncableBatchNorm2dImpl>())
                    : x;
    return graph.relu(graph.add(out, identity));
  }

 private:
  torch::nn::Conv2d conv1_;
  SyncableBatchNorm2d bn1_;
  torch::nn::Conv2d conv2_;
  SyncableBatchNorm2d bn2_;
  torch::nn::Conv2d conv3_;
  SyncableBatchNorm2d bn3_;
  torch::nn::Sequential downsample_;
};

TORCH_MODULE(Bottleneck);

}  // namespace

ResNet50Impl::ResNet50Impl(int64_t num_classes) {
  conv1 = register_module("conv1", conv_no_bias(3, inplanes_, 7, 2));
  bn1 = register_module("bn1", SyncableBatchNorm2d(inplanes_));
  layer1 = register_module("layer1", make_layer(64, 3, 1));
  layer2 = register_module("layer2", make_layer(128, 4, 2));
  layer3 = register_module("layer3", make_layer(256, 6, 2));
  layer4 = register_module("layer4", make_layer(512, 3, 2));
  set_head(*this, "fc", torch::nn::Linear(kEmbeddingDim, num_classes));

  // torchvision leaves fc at Linear's default initialisation.
  torch::NoGradGuard no_grad;
  for (const auto& module : modules(/*include_self=*/false)) {
    if (auto* conv = module->as<torch::nn::Conv2d>()) {
      torch::nn::init::kaiming_normal_(conv->weight, 0, torch::kFanOut, torch::kReLU);
    } else if (auto* norm = module->as<SyncableBatchNorm2d>()) {
      torch::nn::init::ones_(norm->weight);
      torch::nn::init::zeros_(norm->bias);
    }
  }
}

torch::nn::Sequential ResNet50Impl::make_layer(int64_t planes, int64_t blocks, int64_t stride) {
  torch::nn::Sequential downsample{nullptr};
  if (stride != 1 || inplanes_ != planes * kExpansion) {
    downsample = torch::nn::Sequential(conv_no_bias(inplanes_, planes * kExpansion, 1, stride),
                                       SyncableBatchNorm2d(planes * kExpansion));
  }
  torch::nn::Sequential layer;
  layer->push_back(Bottleneck(inplanes_, planes, stride, downsample));
  inplanes_ = planes * kExpansion;
  for (int64_t i = 1; i < blocks; ++i) layer->push_back(Bottleneck(inplanes_, planes, 1, nullptr));
  return layer;
}

torch::Tensor ResNet50Impl::head_input(const torch::Tensor& images) {
  check_images(images);
  torch::Tensor x = bn1->forward(conv1->forward(images)).relu_();
  x = torch::max_pool2d(x, 3, 2, 1);
  x = layer4->forward(layer3->forward(layer2->forward(layer1->forward(x))));
  return torch::adaptive_avg_pool2d(x, {1, 1}).flatten(1);
}

std::function<torch::Tensor(const torch::Tensor&)> ResNet50Impl::optimized_embedding() const {
  InferenceGraph graph;
  InferenceGraph::Value x = graph.max_pool(graph.relu(graph.batch_norm(graph.conv(InferenceGraph::input(), *conv1), *bn1)), 3, 2, 1);
  for (const torch::nn::Sequential& layer : {layer1, layer2, layer3, layer4})
    for (const auto& block : layer->children()) x = block->as<BottleneckImpl>()->append_to(graph, x);
  return checking_images(graph.build(graph.pooled(x)));
}

void ResNet50Impl::init_head_rows(torch::Tensor weight, torch::Tensor bias) {
  // torch's default Linear initialisation (kaiming_uniform_ with a = sqrt(5), as torch::nn::init computes its
  // bound), as torchvision keeps it for fc.
  torch::NoGradGuard no_grad;
  const double fan_in = static_cast<double>(weight.size(1));
  const double gain = torch::nn::init::calculate_gain(torch::kLeakyReLU, std::sqrt(5.0));
  const double weight_bound = std::sqrt(3.0) * (gain / std::sqrt(fan_in));
  weight.uniform_(-weight_bound, weight_bound, generator());
  const double bound = 1.0 / std::sqrt(fan_in);
  bias.uniform_(-bound, bound, generator());
}

}  // namespace ile::encoders
