#pragma once
#include "ile/encoders/encoder.h"

#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/pimpl.h>

#include <memory>
#include <string>

namespace ile::encoders {

// torchvision's vgg16 (configuration D, no batch norm): `features` (13 convs with ReLU, 5 max pools),
// adaptive average pooling to 7x7, `classifier` = [fc6, ReLU, Dropout, fc7, ReLU, Dropout, Linear(4096, n)].
// The head input is fc7 after its ReLU; with gap512 the embedding is instead the global average of
// `features`.
class Vgg16Impl : public EncoderImpl {
 public:
  explicit Vgg16Impl(int64_t num_classes = 1000, bool gap512 = false);

  torch::Tensor head_input(const torch::Tensor& images) override;
  torch::Tensor embed(const torch::Tensor& images) override;
  double head_dropout() const override { return kDropout; }
  std::string arch() const override { return "vgg16"; }
  int64_t embedding_dim() const override { return gap512_ ? kConvChannels : kFcWidth; }

  static constexpr int64_t kConvChannels = 512;
  static constexpr int64_t kFcWidth = 4096;
  static constexpr double kDropout = 0.5;

  torch::nn::Sequential features;
  // Holds the Linear layers under torchvision's indices "0" (fc6), "3" (fc7) and "6" (the head); its ReLUs
  // and Dropouts have no parameters and are applied functionally.
  std::shared_ptr<torch::nn::Module> classifier;
  torch::nn::Linear fc6{nullptr}, fc7{nullptr};

 protected:
  void init_head_rows(torch::Tensor weight, torch::Tensor bias) override;

 private:
  bool gap512_;
};

TORCH_MODULE(Vgg16);

}  // namespace ile::encoders
