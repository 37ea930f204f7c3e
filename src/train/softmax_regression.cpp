#include "ile/train/softmax_regression.h"

#include <torch/torch.h>

#include <algorithm>
#include <stdexcept>

namespace ile::train {

namespace {

at::Tensor to_tensor(const memory::MatrixRef& rows) {
  const descriptors::Matrix dense = rows;  // a Ref's rows may be strided
  // from_blob does not copy: clone so the tensor outlives nothing it borrows.
  return torch::from_blob(const_cast<float*>(dense.data()), {dense.rows(), dense.cols()}, torch::kFloat32).clone();
}

}  // namespace

SoftmaxRegression::SoftmaxRegression(FinetuneConfig config) : config_(config) {
  if (config_.batch_size < 1) throw std::invalid_argument("train.batch_size must be positive");
}

std::vector<std::uint64_t> SoftmaxRegression::add(const memory::MatrixRef& descriptors, const std::vector<int>& labels,
                                                  const std::vector<std::uint64_t>& view_ids) {
  if (labels.empty()) return view_ids;
  const int64_t classes = *std::max_element(labels.begin(), labels.end()) + 1;
  if (!classifier_ || classifier_->weight.size(0) < classes) {
    torch::nn::Linear grown(descriptors.cols(), classes);
    if (classifier_) {
      torch::NoGradGuard no_grad;
      const int64_t old = classifier_->weight.size(0);
      grown->weight.slice(0, 0, old).copy_(classifier_->weight);
      grown->bias.slice(0, 0, old).copy_(classifier_->bias);
    }
    classifier_ = grown;
  }
  const at::Tensor inputs = to_tensor(descriptors);
  const at::Tensor targets = torch::tensor(std::vector<int64_t>(labels.begin(), labels.end()), torch::kLong);
  torch::optim::SGD optimizer(classifier_->parameters(), torch::optim::SGDOptions(config_.head_lr)
                                                             .momentum(config_.momentum)
                                                             .weight_decay(config_.weight_decay));
  for (int epoch = 0; epoch < config_.head_epochs; ++epoch) {
    const at::Tensor order = epoch_order(config_.seed, epochs_run_++, inputs.size(0));
    for (int64_t start = 0; start < inputs.size(0); start += config_.batch_size) {
      const at::Tensor batch = order.slice(0, start, start + config_.batch_size);
      clear_gradients(optimizer);
      torch::nn::functional::cross_entropy(classifier_(inputs.index_select(0, batch)), targets.index_select(0, batch))
          .backward();
      optimizer.step();
    }
  }
  return view_ids;
}

std::vector<memory::Prediction> SoftmaxRegression::predict(const memory::MatrixRef& descriptors) const {
  std::vector<memory::Prediction> predictions(static_cast<std::size_t>(descriptors.rows()),
                                              {memory::Prediction::kUnknown, 0.0f, 0.0f});
  if (!classifier_) return predictions;
  c10::InferenceMode inference;
  const std::tuple<at::Tensor, at::Tensor> best = 
      torch::softmax(torch::nn::functional::linear(to_tensor(descriptors), classifier_->weight, classifier_->bias), 1).max(1);
  const at::Tensor probability = std::get<0>(best).contiguous(), label = std::get<1>(best).contiguous();
  for (std::size_t i = 0; i < predictions.size(); ++i) {
    predictions[i].label = static_cast<int>(label.data_ptr<int64_t>()[i]);
    predictions[i].confidence = probability.data_ptr<float>()[i];
  }
  return predictions;
}

int64_t SoftmaxRegression::parameter_count() const {
  return classifier_ ? classifier_->weight.numel() + classifier_->bias.numel() : 0;
}

}  // namespace ile::train
