#pragma once
#include <ATen/CPUGeneratorImpl.h>
#include <torch/nn/module.h>
#include <torch/nn/modules/linear.h>

#include "ile/encoders/batch_norm.h"

#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace ile::encoders {

// A torchvision classification network split as thesis Ch. 8 uses it: a backbone whose last global pooling
// output is the embedding, and a replaceable linear head. Parameter and buffer names equal torchvision's, so
// converted torchvision weights load one to one.
class EncoderImpl : public torch::nn::Module {
 public:
  // What the head consumes, for images N x 3 x H x W (ImageNet-normalised): N x in_features of the head.
  virtual torch::Tensor head_input(const torch::Tensor& images) = 0;
  // The embedding, N x embedding_dim(), not L2-normalised: head_input, except vgg16 with gap512.
  virtual torch::Tensor embed(const torch::Tensor& images) { return head_input(images); }
  // Logits: head(dropout(head_input)), dropout as torchvision places it before the last Linear.
  torch::Tensor forward(const torch::Tensor& images);
  virtual double head_dropout() const { return 0.0; }
  // The eval-mode embedding compiled to oneDNN primitives from the current weights: BatchNorm folded into the
  // convolutions, activations and residual sums fused into them as post-ops. Empty for networks without it
  // (vgg16). Equal to embed() in eval mode up to float rounding; build it again after the weights change.
  virtual std::function<torch::Tensor(const torch::Tensor&)> optimized_embedding() const { return {}; }

  virtual std::string arch() const = 0;
  virtual int64_t embedding_dim() const = 0;
  int64_t num_classes() const;

  // Resizes the head to n classes: rows of existing classes are kept, new rows initialised as torchvision
  // initialises that head. The head is then a new module: optimisers must be given its parameters again.
  void set_num_classes(int64_t n);
  torch::nn::Linear& head() { return head_; }
  // Parameters of the backbone only (everything but the head).
  std::vector<torch::Tensor> backbone_parameters();
  // Every BatchNorm layer normalises with statistics summed by `reducer` while training (SyncBatchNorm), or
  // with its own minibatch's again for nullptr. `reducer` must outlive that use.
  void set_batch_norm_reducer(const StatisticsReducer* reducer);
  // Rows [begin, end) of a minibatch of `size` views that ranks split, the rows this rank computes: dropout then
  // draws the whole minibatch's mask, as one rank would, and applies these rows of it. {0, 0, 0}: the input is
  // the whole minibatch.
  struct MinibatchSlice {
    int64_t size = 0, begin = 0, end = 0;
  };
  void set_minibatch_slice(MinibatchSlice slice) { slice_ = slice; }
  // The generator of its draws in training (dropout, new head rows, and the finetuner's flips): LibTorch's
  // default CPU generator, whose state a run's checkpoints keep, unless set. A retrain beside other work sets one
  // of its own, so that nothing else the process draws changes its numbers.
  void set_generator(at::Generator generator) { generator_ = std::move(generator); }
  at::Generator& generator() { return generator_; }

 protected:
  // Registers `head` under `name` inside `owner` (the module holding it in torchvision, e.g. `classifier`).
  void set_head(torch::nn::Module& owner, const std::string& name, torch::nn::Linear head);
  // How torchvision initialises new head rows for this network, drawing from generator().
  virtual void init_head_rows(torch::Tensor weight, torch::Tensor bias) = 0;
  // Throws std::invalid_argument unless `images` is an N x 3 x H x W batch of the network's type: float32, or
  // float64 for a network converted to double (tests that take rounding out of a comparison).
  void check_images(const torch::Tensor& images) const;
  // `embed` (a float32 graph), with the check for float32 images first.
  static std::function<torch::Tensor(const torch::Tensor&)> checking_images(
      std::function<torch::Tensor(const torch::Tensor&)> embed);
  // torch::dropout in training, the mask drawn for the whole minibatch of set_minibatch_slice.
  torch::Tensor dropout(const torch::Tensor& x, double p);

 private:
  torch::nn::Linear head_{nullptr};
  torch::nn::Module* head_owner_ = nullptr;
  std::string head_name_;
  MinibatchSlice slice_;
  at::Generator generator_ = at::detail::getDefaultCPUGenerator();
};

// torch::dropout(x, p, true) drawing its mask from `generator`.
torch::Tensor dropout(const torch::Tensor& x, double p, at::Generator& generator);

using Encoder = std::shared_ptr<EncoderImpl>;

const std::vector<std::string>& encoder_archs();  // mobilenet_v2, resnet50, vgg16
bool is_encoder_arch(const std::string& name);

struct EncoderOptions {
  int64_t num_classes = 1000;
  bool vgg_gap512 = false;  // vgg16: embed the pooled conv features (512) instead of fc7 (4096)
};

// Builds an architecture with torchvision's random initialisation from the global torch seed. Throws
// std::invalid_argument for an unknown name.
Encoder make_encoder(const std::string& arch, const EncoderOptions& options = {});

}  // namespace ile::encoders
