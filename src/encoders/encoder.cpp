#include "ile/encoders/encoder.h"

#include "ile/encoders/mobilenet_v2.h"
#include "ile/encoders/resnet.h"
#include "ile/encoders/vgg.h"

#include <torch/torch.h>

#include <algorithm>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace ile::encoders {
namespace {

void check_num_classes(const std::string& arch, int64_t n) {
  if (n < 1) {
    throw std::invalid_argument(arch + ": number of classes must be positive, got " + std::to_string(n));
  }
}

std::string joined_archs() {
  std::string joined;
  for (const std::string& arch : encoder_archs()) joined += (joined.empty() ? "" : ", ") + arch;
  return joined;
}

void require_images(const torch::Tensor& images, c10::ScalarType type) {
  if (images.dim() != 4 || images.size(1) != 3 || images.scalar_type() != type) {
    std::ostringstream message;
    message << "encoder expects images of the network's type " << type << " and of shape N x 3 x H x W, got "
            << images.scalar_type() << " of shape " << images.sizes();
    throw std::invalid_argument(message.str());
  }
}

}  // namespace

torch::Tensor EncoderImpl::forward(const torch::Tensor& images) {
  return head_->forward(dropout(head_input(images), head_dropout()));
}

torch::Tensor dropout(const torch::Tensor& x, double p, at::Generator& generator) {
  // What torch::dropout does on the CPU (ATen's _dropout_impl), with the generator given.
  if (p == 0 || x.numel() == 0) return x;
  return x * torch::empty_like(x).bernoulli_(1 - p, generator).div_(1 - p);
}

torch::Tensor EncoderImpl::dropout(const torch::Tensor& x, double p) {
  if (!is_training() || p == 0) return x;
  if (slice_.size == 0 || slice_.size == x.size(0)) return encoders::dropout(x, p, generator_);
  // What torch::dropout draws for the whole minibatch (a Bernoulli mask scaled by 1 / (1 - p)), this slice's rows.
  std::vector<int64_t> shape = x.sizes().vec();
  shape[0] = slice_.size;
  const torch::Tensor noise = torch::empty(shape, x.options()).bernoulli_(1 - p, generator_).div_(1 - p);
  return x * noise.slice(0, slice_.begin, slice_.end);
}

int64_t EncoderImpl::num_classes() const { return head_->weight.size(0); }

void EncoderImpl::set_num_classes(int64_t n) {
  check_num_classes(arch(), n);
  const torch::nn::Linear old_head = head_;
  torch::nn::Linear new_head(old_head->weight.size(1), n);
  new_head->to(old_head->weight.device(), old_head->weight.scalar_type());
  new_head->train(is_training());
  {
    torch::NoGradGuard no_grad;
    // Linear's constructor initialised the new head from the default generator (in the default dtype), and every
    // value is set below: another generator draws as many, so that its stream stays where the default's would be.
    if (!(generator_ == at::detail::getDefaultCPUGenerator())) {
      torch::empty(new_head->weight.sizes(), torch::get_default_dtype()).uniform_(0, 1, generator_);
      torch::empty(new_head->bias.sizes(), torch::get_default_dtype()).uniform_(0, 1, generator_);
    }
    const int64_t kept = std::min(old_head->weight.size(0), n);
    new_head->weight.narrow(0, 0, kept).copy_(old_head->weight.narrow(0, 0, kept));
    new_head->bias.narrow(0, 0, kept).copy_(old_head->bias.narrow(0, 0, kept));
    if (n > kept) {
      init_head_rows(new_head->weight.narrow(0, kept, n - kept), new_head->bias.narrow(0, kept, n - kept));
    }
  }
  set_head(*head_owner_, head_name_, new_head);
}

void EncoderImpl::set_batch_norm_reducer(const StatisticsReducer* reducer) {
  for (const auto& module : modules(/*include_self=*/false))
    if (auto* norm = module->as<SyncableBatchNorm2dImpl>()) norm->set_reducer(reducer);
}

std::vector<torch::Tensor> EncoderImpl::backbone_parameters() {
  std::vector<torch::Tensor> backbone;
  for (const torch::Tensor& parameter : parameters()) {
    if (!parameter.is_same(head_->weight) && !parameter.is_same(head_->bias)) backbone.push_back(parameter);
  }
  return backbone;
}

void EncoderImpl::set_head(torch::nn::Module& owner, const std::string& name, torch::nn::Linear head) {
  // Replacing keeps the child's place among its siblings, so parameter order stays torchvision's.
  if (owner.named_children().contains(name)) {
    owner.replace_module(name, head);
  } else {
    owner.register_module(name, head);
  }
  head_ = std::move(head);
  head_owner_ = &owner;
  head_name_ = name;
}

void EncoderImpl::check_images(const torch::Tensor& images) const {
  require_images(images, head_->weight.scalar_type());
}

std::function<torch::Tensor(const torch::Tensor&)> EncoderImpl::checking_images(
    std::function<torch::Tensor(const torch::Tensor&)> embed) {
  return [embed = std::move(embed)](const torch::Tensor& images) {
    require_images(images, torch::kFloat);
    return embed(images);
  };
}

const std::vector<std::string>& encoder_archs() {
  static const std::vector<std::string> archs = {"mobilenet_v2", "resnet50", "vgg16"};
  return archs;
}

bool is_encoder_arch(const std::string& name) {
  const std::vector<std::string>& archs = encoder_archs();
  return std::find(archs.begin(), archs.end(), name) != archs.end();
}

Encoder make_encoder(const std::string& arch, const EncoderOptions& options) {
  if (is_encoder_arch(arch)) check_num_classes(arch, options.num_classes);
  if (arch == "mobilenet_v2") return std::make_shared<MobileNetV2Impl>(options.num_classes);
  if (arch == "resnet50") return std::make_shared<ResNet50Impl>(options.num_classes);
  if (arch == "vgg16") return std::make_shared<Vgg16Impl>(options.num_classes, options.vgg_gap512);
  throw std::invalid_argument("unknown encoder arch '" + arch + "'; valid archs: " + joined_archs());
}

}  // namespace ile::encoders
