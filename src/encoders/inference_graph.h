#pragma once
// Private to the encoders stage: keeps oneDNN's headers out of the public ones.
#include "ile/encoders/batch_norm.h"
#include <torch/nn/modules/conv.h>

#include <functional>
#include <memory>
#include <vector>

namespace ile::encoders {

// A network's eval-mode forward compiled to oneDNN primitives (the library LibTorch runs its convolutions on)
// with what neither LibTorch eager nor TorchScript's optimize_for_inference fuses on this build: every
// BatchNorm folded into its convolution, and the activation (clip for ReLU6, ReLU) and the residual sum done by
// the convolution as post-ops, while its output is still in cache, instead of one more pass over memory each.
//
// The forward is traced in execution order, one call per operation; a Value names an operation's output.
// batch_norm, hardtanh, relu and add attach to the convolution that produced their operand, so that operand
// must not have been used by another operation yet. Primitives are made for each input shape on first use;
// those of the four most recently used shapes are kept.
class InferenceGraph {
 public:
  using Value = int;

  InferenceGraph();
  ~InferenceGraph();

  static Value input() { return 0; }
  Value conv(Value x, const torch::nn::Conv2dImpl& conv);
  Value batch_norm(Value x, const SyncableBatchNorm2dImpl& norm);
  Value hardtanh(Value x, double low, double high);
  Value relu(Value x);
  Value max_pool(Value x, int64_t kernel, int64_t stride, int64_t padding);
  // One operand must be a convolution's output, traced after everything else that reads the other operand;
  // the other is summed into it in place.
  Value add(Value a, Value b);
  // Global average pooling, N x C.
  Value pooled(Value x);

  // The forward from the input images (N x C x H x W float, contiguous or channels_last, as the encoder's
  // check_images has checked) to `output`, which must be pooled(); call once.
  std::function<torch::Tensor(const torch::Tensor&)> build(Value output);

  struct Node;
  struct PostOp;

 private:
  Node& convolution_output(Value x, const char* operation);
  // Appends the activation to the convolution that produced x.
  Value activate(Value x, const char* operation, const PostOp& activation);
  Value append(Node node);

  std::vector<Node> nodes_;
};

}  // namespace ile::encoders
