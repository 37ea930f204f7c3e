#include "ile/encoders/preprocess.h"

#include "ile/vision/image.h"

#include <opencv2/imgproc.hpp>
#include <torch/torch.h>

#include <stdexcept>
#include <string>

namespace ile::encoders {

at::Tensor to_input_batch(const std::vector<cv::Mat>& images, int side, bool channels_last) {
  if (side <= 0) throw std::invalid_argument("input size must be positive, got " + std::to_string(side));
  // N x H x W x C contiguous is exactly the channels_last layout of the N x C x H x W view below.
  at::Tensor batch = torch::empty({static_cast<int64_t>(images.size()), side, side, 3}, torch::kFloat32);
  for (std::size_t i = 0; i < images.size(); ++i) {
    const cv::Mat& image = images[i];
    if (image.empty() || image.depth() != CV_8U)
      throw std::invalid_argument("image " + std::to_string(i) + " is empty or not 8-bit");
    if (image.channels() != 1 && image.channels() != 3 && image.channels() != 4)
      throw std::invalid_argument("image " + std::to_string(i) + " has an unsupported channel count");
    // Resized first: resizing works on each channel alone, so this equals converting first, and a camera's 640 x
    // 480 frame is then converted at the input's size.
    const cv::Mat resized = vision::resize_square(image, side);
    cv::Mat rgb;
    cv::cvtColor(resized, rgb, image.channels() == 1 ? cv::COLOR_GRAY2RGB
                               : image.channels() == 3 ? cv::COLOR_BGR2RGB : cv::COLOR_BGRA2RGB);
    cv::Mat normalized(side, side, CV_32FC3, batch[static_cast<int64_t>(i)].data_ptr<float>());
    rgb.convertTo(normalized, CV_32FC3, 1.0 / 255.0);
    cv::subtract(normalized, cv::Scalar(kImageNetMean[0], kImageNetMean[1], kImageNetMean[2]), normalized);
    cv::divide(normalized, cv::Scalar(kImageNetStd[0], kImageNetStd[1], kImageNetStd[2]), normalized);
  }
  at::Tensor nchw = batch.permute({0, 3, 1, 2});
  return channels_last ? nchw : nchw.contiguous();
}

void set_weight_layout(torch::nn::Module& module, at::MemoryFormat format) {
  torch::NoGradGuard no_grad;
  for (at::Tensor& parameter : module.parameters())
    // The RGB stem convolution is left alone: autograd returns its gradient contiguous, and a weight of another
    // layout would make every backward pass copy it (LibTorch warns "gradient layout contract").
    if (parameter.dim() == 4 && parameter.size(1) != 3) parameter.set_data(parameter.data().contiguous(format));
}

}  // namespace ile::encoders
