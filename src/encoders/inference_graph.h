#pragma once
// Private to the encoders stage: keeps the TorchScript headers out of the public ones.
#include <torch/nn/modules/batchnorm.h>
#include <torch/nn/modules/conv.h>

#include <functional>
#include <memory>
#include <string>

namespace torch::jit {
struct Module;
}

namespace ile::encoders {

// Writes a network's eval-mode forward as TorchScript source over the network's own tensors, then freezes it
// and runs optimize_for_inference: BatchNorm folded into the convolutions, convolutions prepacked for oneDNN
// with their activations fused. It is what torch.jit.optimize_for_inference does to a torchvision model in
// Python, done in C++ from ILE's modules. Values are names of TorchScript variables.
class InferenceGraph {
 public:
  InferenceGraph();
  ~InferenceGraph();

  std::string conv(const std::string& x, const torch::nn::Conv2dImpl& conv);
  std::string batch_norm(const std::string& x, const torch::nn::BatchNorm2dImpl& norm);
  std::string hardtanh(const std::string& x, double low, double high);
  std::string relu(const std::string& x);
  std::string max_pool(const std::string& x, int64_t kernel, int64_t stride, int64_t padding);
  std::string add(const std::string& a, const std::string& b);
  // Global average pooling, flattened to N x C.
  std::string pooled(const std::string& x);

  // The frozen, optimised forward from the graph's input ("x") to `output`; call once.
  std::function<torch::Tensor(const torch::Tensor&)> build(const std::string& output);
  static std::string input() { return "x"; }

 private:
  std::string assign(const std::string& expression);
  std::string attribute(const torch::Tensor& tensor);

  std::unique_ptr<torch::jit::Module> module_;
  std::string body_;
  int values_ = 0;
  int attributes_ = 0;
};

}  // namespace ile::encoders
