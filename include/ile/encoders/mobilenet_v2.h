#pragma once
#include "ile/encoders/encoder.h"

#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/pimpl.h>

#include <memory>
#include <string>

namespace ile::encoders {

// torchvision's mobilenet_v2 at width 1.0: `features` (stem, 17 inverted residual blocks, 1x1 conv to 1280),
// global average pooling, `classifier` = [Dropout(0.2), Linear(1280, n)].
class MobileNetV2Impl : public EncoderImpl {
 public:
  explicit MobileNetV2Impl(int64_t num_classes = 1000);

  torch::Tensor head_input(const torch::Tensor& images) override;
  double head_dropout() const override { return 0.2; }
  std::function<torch::Tensor(const torch::Tensor&)> optimized_embedding() const override;
  std::string arch() const override { return "mobilenet_v2"; }
  int64_t embedding_dim() const override { return kLastChannels; }

  static constexpr int64_t kLastChannels = 1280;

  torch::nn::Sequential features;
  // Holds only the head, as child "1": the dropout before it (torchvision's "0") has no parameters and is
  // applied by forward().
  std::shared_ptr<torch::nn::Module> classifier;

 protected:
  void init_head_rows(torch::Tensor weight, torch::Tensor bias) override;
};

TORCH_MODULE(MobileNetV2);

}  // namespace ile::encoders
