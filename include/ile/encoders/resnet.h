#pragma once
#include "ile/encoders/encoder.h"

#include "ile/encoders/batch_norm.h"
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>

#include <string>

namespace ile::encoders {

// torchvision's resnet50 (v1.5: the stride of a downsampling Bottleneck sits on its 3x3 conv): conv1, bn1,
// max pooling, layer1..layer4 of 3, 4, 6, 3 Bottlenecks, global average pooling, `fc` = Linear(2048, n).
class ResNet50Impl : public EncoderImpl {
 public:
  explicit ResNet50Impl(int64_t num_classes = 1000);

  torch::Tensor head_input(const torch::Tensor& images) override;
  std::function<torch::Tensor(const torch::Tensor&)> optimized_embedding() const override;
  std::string arch() const override { return "resnet50"; }
  int64_t embedding_dim() const override { return kEmbeddingDim; }

  static constexpr int64_t kEmbeddingDim = 2048;

  torch::nn::Conv2d conv1{nullptr};
  SyncableBatchNorm2d bn1{nullptr};
  torch::nn::Sequential layer1{nullptr}, layer2{nullptr}, layer3{nullptr}, layer4{nullptr};

 protected:
  void init_head_rows(torch::Tensor weight, torch::Tensor bias) override;

 private:
  // One stage of `blocks` Bottlenecks of width `planes`, the first one striding by `stride`.
  torch::nn::Sequential make_layer(int64_t planes, int64_t blocks, int64_t stride);

  int64_t inplanes_ = 64;
};

TORCH_MODULE(ResNet50);

}  // namespace ile::encoders
