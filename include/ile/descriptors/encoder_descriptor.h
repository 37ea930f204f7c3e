#pragma once
#include "ile/descriptors/descriptor.h"
#include "ile/encoders/encoder.h"

#include <cstdint>
#include <filesystem>
#include <string>

namespace ile::descriptors {

struct EncoderConfig {
  std::filesystem::path weights;  // ILE weight file; empty = seeded random init
  int input_size = 224;           // views are resized to input_size x input_size
  bool normalize = true;          // L2-normalise embeddings
  bool gap512 = false;            // vgg16: pooled conv features (512) instead of fc7 (4096)
  bool channels_last = true;
  bool optimize_inference = false;  // describe with a graph optimised for inference (not vgg16; rounding differs)
  int batch_size = 64;            // images per forward pass
  std::uint64_t seed = 0;         // random init when there are no weights
};

// Thesis Ch. 8's object model: "the normalized output of the last global pooling layer before the final
// classification layer" of a CNN. Inference runs in eval mode under InferenceMode.
class EncoderDescriptor : public Descriptor {
 public:
  EncoderDescriptor(const std::string& arch, EncoderConfig config);

  std::string name() const override { return encoder_->arch(); }
  std::string summary() const override;
  Matrix describe(const std::vector<cv::Mat>& images) override;
  int version() const override { return version_; }

  encoders::EncoderImpl& encoder() { return *encoder_; }
  const EncoderConfig& config() const { return config_; }
  // Called after the encoder's weights changed, so that cached descriptors are recomputed.
  void mark_changed() { ++version_; }

 private:
  EncoderConfig config_;
  encoders::Encoder encoder_;
  std::string origin_;  // where the weights came from
  int version_ = 0;
  // Builds the optimised graph again when the weights changed since it was built (optimize_inference only).
  void refresh_optimized();

  std::function<at::Tensor(const at::Tensor&)> optimized_;  // built from the weights of `optimized_version_`
  int optimized_version_ = -1;
};

}  // namespace ile::descriptors
