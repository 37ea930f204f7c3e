#pragma once
#include <ATen/core/Tensor.h>
#include <torch/nn/module.h>
#include <opencv2/core/mat.hpp>

#include <array>
#include <vector>

namespace ile::encoders {

inline constexpr std::array<float, 3> kImageNetMean = {0.485f, 0.456f, 0.406f};  // RGB
inline constexpr std::array<float, 3> kImageNetStd = {0.229f, 0.224f, 0.225f};

// uint8 views (gray, BGR or BGRA as OpenCV decodes) to the network input: resized to side x side, RGB, gray
// replicated to three channels, scaled to [0,1] and ImageNet-normalised; N x 3 x side x side float32, stored
// channels_last (the faster layout for these CNNs on CPU) unless `channels_last` is false.
at::Tensor to_input_batch(const std::vector<cv::Mat>& images, int side, bool channels_last = true);

// Stores the convolution weights of `module` (4-d parameters, but for the 3-channel stem) in `format`, so
// convolutions on channels_last input do not convert their weights on every call.
void set_weight_layout(torch::nn::Module& module, at::MemoryFormat format);

}  // namespace ile::encoders
