#include "ile/descriptors/encoder_descriptor.h"

#include "ile/encoders/preprocess.h"
#include "ile/encoders/weights.h"

#include <torch/torch.h>

#include <stdexcept>

namespace ile::descriptors {

EncoderDescriptor::EncoderDescriptor(const std::string& arch, EncoderConfig config) : config_(std::move(config)) {
  if (config_.input_size < 32) throw std::invalid_argument("encoder input size must be at least 32 px");
  if (config_.batch_size < 1) throw std::invalid_argument("encoder batch size must be at least 1");
  encoders::EncoderOptions options;
  options.vgg_gap512 = config_.gap512;
  if (config_.weights.empty()) {
    torch::manual_seed(config_.seed);
    encoder_ = encoders::make_encoder(arch, options);
    origin_ = "random init with seed " + std::to_string(config_.seed) + ", no weights given";
  } else {
    encoder_ = encoders::load_encoder(config_.weights, options);
    if (encoder_->arch() != arch)
      throw std::invalid_argument(config_.weights.string() + " holds " + encoder_->arch() + " weights, not " + arch);
    origin_ = "weights " + config_.weights.string();
  }
  if (config_.channels_last) encoders::set_weight_layout(*encoder_, at::MemoryFormat::ChannelsLast);
  encoder_->eval();
  refresh_optimized();  // now, so that summary() can say whether the network has the graph
}

void EncoderDescriptor::refresh_optimized() {
  if (!config_.optimize_inference || optimized_version_ == version_) return;
  optimized_ = encoder_->optimized_embedding();
  optimized_version_ = version_;
}

std::string EncoderDescriptor::summary() const {
  return encoder_->arch() + " (" + origin_ + "), " + std::to_string(config_.input_size) + " px, " +
         (optimized_ ? "optimised for inference, " : "") +
         std::to_string(encoder_->embedding_dim()) + "-d" + (config_.normalize ? ", L2-normalised" : "");
}

Matrix EncoderDescriptor::describe(const std::vector<cv::Mat>& images) {
  Matrix described(static_cast<Eigen::Index>(images.size()), encoder_->embedding_dim());
  const bool was_training = encoder_->is_training();
  encoder_->eval();
  refresh_optimized();
  {
    c10::InferenceMode inference;
    for (std::size_t start = 0; start < images.size(); start += config_.batch_size) {
      const std::size_t count = std::min<std::size_t>(config_.batch_size, images.size() - start);
      const std::vector<cv::Mat> chunk(images.begin() + start, images.begin() + start + count);
      const at::Tensor inputs = encoders::to_input_batch(chunk, config_.input_size, config_.channels_last);
      at::Tensor embedding = optimized_ ? optimized_(inputs) : encoder_->embed(inputs);
      if (config_.normalize) embedding = torch::nn::functional::normalize(embedding, torch::nn::functional::NormalizeFuncOptions().dim(1));
      embedding = embedding.contiguous();
      std::memcpy(described.row(static_cast<Eigen::Index>(start)).data(), embedding.data_ptr<float>(),
                  embedding.numel() * sizeof(float));
    }
  }
  encoder_->train(was_training);
  return described;
}

}  // namespace ile::descriptors
