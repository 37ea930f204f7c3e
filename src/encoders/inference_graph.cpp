#include "inference_graph.h"

#include <torch/script.h>
#include <torch/torch.h>

#include <sstream>

namespace ile::encoders {
namespace {

std::string int_list(at::IntArrayRef values) {
  std::ostringstream out;
  out << '[';
  for (std::size_t i = 0; i < values.size(); ++i) out << (i ? ", " : "") << values[i];
  return out.str() + ']';
}

std::string number(double value) {
  std::ostringstream out;
  out.precision(17);
  out << value;
  const std::string text = out.str();
  return text.find_first_of(".e") == std::string::npos ? text + ".0" : text;
}

}  // namespace

InferenceGraph::InferenceGraph() : module_(std::make_unique<torch::jit::Module>("IleInferenceGraph")) {}
InferenceGraph::~InferenceGraph() = default;

std::string InferenceGraph::assign(const std::string& expression) {
  const std::string name = "v" + std::to_string(values_++);
  body_ += "    " + name + " = " + expression + "\n";
  return name;
}

std::string InferenceGraph::attribute(const torch::Tensor& tensor) {
  const std::string name = "t" + std::to_string(attributes_++);
  module_->register_buffer(name, tensor.detach());
  return "self." + name;
}

std::string InferenceGraph::conv(const std::string& x, const torch::nn::Conv2dImpl& conv) {
  const auto& o = conv.options;
  const std::string bias = conv.bias.defined() && conv.bias.numel() > 0 ? attribute(conv.bias) : "None";
  return assign("torch.conv2d(" + x + ", " + attribute(conv.weight) + ", " + bias + ", " + int_list(o.stride()) +
                ", " + int_list(c10::get<torch::ExpandingArray<2>>(o.padding())) + ", " + int_list(o.dilation()) +
                ", " + std::to_string(o.groups()) + ")");
}

std::string InferenceGraph::batch_norm(const std::string& x, const torch::nn::BatchNorm2dImpl& norm) {
  return assign("torch.batch_norm(" + x + ", " + attribute(norm.weight) + ", " + attribute(norm.bias) + ", " +
                attribute(norm.running_mean) + ", " + attribute(norm.running_var) + ", False, 0.0, " +
                number(norm.options.eps()) + ", False)");
}

std::string InferenceGraph::hardtanh(const std::string& x, double low, double high) {
  return assign("torch.hardtanh(" + x + ", " + number(low) + ", " + number(high) + ")");
}

std::string InferenceGraph::relu(const std::string& x) { return assign("torch.relu(" + x + ")"); }

std::string InferenceGraph::max_pool(const std::string& x, int64_t kernel, int64_t stride, int64_t padding) {
  return assign("torch.max_pool2d(" + x + ", " + int_list({kernel, kernel}) + ", " + int_list({stride, stride}) + ", " +
                int_list({padding, padding}) + ", [1, 1], False)");
}

std::string InferenceGraph::add(const std::string& a, const std::string& b) { return assign(a + " + " + b); }

std::string InferenceGraph::pooled(const std::string& x) {
  return assign("torch.flatten(torch.adaptive_avg_pool2d(" + x + ", [1, 1]), 1)");
}

std::function<torch::Tensor(const torch::Tensor&)> InferenceGraph::build(const std::string& output) {
  module_->define("def forward(self, " + input() + ": Tensor) -> Tensor:\n" + body_ + "    return " + output + "\n");
  module_->eval();
  torch::jit::Module frozen = torch::jit::freeze(*module_);
  auto optimized = std::make_shared<torch::jit::Module>(torch::jit::optimize_for_inference(frozen));
  return [optimized](const torch::Tensor& images) { return optimized->forward({images}).toTensor(); };
}

}  // namespace ile::encoders
