#include "ile/encoders/vgg.h"

#include <torch/torch.h>

namespace ile::encoders {
namespace {

// Configuration D: five stages of 3x3 convs (each followed by ReLU), each stage ending in a 2x2 max pooling.
struct Stage {
  int64_t channels;
  int64_t convs;
};
constexpr Stage kConfigD[] = {{64, 2}, {128, 2}, {256, 3}, {512, 3}, {512, 3}};
constexpr int64_t kPooledSide = 7;

// One Sequential of Conv, ReLU, ..., MaxPool, so that the convs get torchvision's indices (0, 2, 5, ...).
torch::nn::Sequential make_features() {
  torch::nn::Sequential features;
  int64_t channels = 3;
  for (const Stage& stage : kConfigD) {
    for (int64_t i = 0; i < stage.convs; ++i) {
      features->push_back(
          torch::nn::Conv2d(torch::nn::Conv2dOptions(channels, stage.channels, 3).padding(1)));
      features->push_back(torch::nn::ReLU(torch::nn::ReLUOptions().inplace(true)));
      channels = stage.channels;
    }
    features->push_back(torch::nn::MaxPool2d(torch::nn::MaxPool2dOptions(2).stride(2)));
  }
  return features;
}

}  // namespace

Vgg16Impl::Vgg16Impl(int64_t num_classes, bool gap512)
    : features(make_features()), classifier(std::make_shared<torch::nn::Module>()), gap512_(gap512) {
  register_module("features", features);
  register_module("classifier", classifier);
  fc6 = classifier->register_module("0",
                                    torch::nn::Linear(kConvChannels * kPooledSide * kPooledSide, kFcWidth));
  fc7 = classifier->register_module("3", torch::nn::Linear(kFcWidth, kFcWidth));
  set_head(*classifier, "6", torch::nn::Linear(kFcWidth, num_classes));

  torch::NoGradGuard no_grad;
  for (const auto& module : modules(/*include_self=*/false)) {
    if (auto* conv = module->as<torch::nn::Conv2d>()) {
      torch::nn::init::kaiming_normal_(conv->weight, 0, torch::kFanOut, torch::kReLU);
      torch::nn::init::zeros_(conv->bias);
    } else if (auto* linear = module->as<torch::nn::Linear>()) {
      init_head_rows(linear->weight, linear->bias);
    }
  }
}

torch::Tensor Vgg16Impl::head_input(const torch::Tensor& images) {
  check_images(images);
  torch::Tensor x = torch::adaptive_avg_pool2d(features->forward(images), {kPooledSide, kPooledSide});
  x = fc6->forward(x.flatten(1)).relu_();
  x = dropout(x, kDropout);
  return fc7->forward(x).relu_();
}

torch::Tensor Vgg16Impl::embed(const torch::Tensor& images) {
  if (!gap512_) return head_input(images);
  check_images(images);
  return torch::adaptive_avg_pool2d(features->forward(images), {1, 1}).flatten(1);
}

void Vgg16Impl::init_head_rows(torch::Tensor weight, torch::Tensor bias) {
  // torchvision initialises every Linear of VGG this way, fc6 and fc7 too.
  torch::NoGradGuard no_grad;
  weight.normal_(0, 0.01, generator());
  bias.zero_();
}

}  // namespace ile::encoders
