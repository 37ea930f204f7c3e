#include "ile/encoders/weights.h"

#include <algorithm>
#include <functional>
#include <iomanip>
#include <iostream>
#include <memory>
#include <numeric>
#include <sstream>
#include <string>
#include <string_view>
#include <vector>

#include "commands.h"

namespace ile::cli {
namespace {

std::string shape_text(const std::vector<int64_t>& shape) {
  std::ostringstream text;
  text << '[';
  for (std::size_t i = 0; i < shape.size(); ++i) text << (i > 0 ? ", " : "") << shape[i];
  text << ']';
  return text.str();
}

int64_t element_count(const std::vector<int64_t>& shape) {
  return std::accumulate(shape.begin(), shape.end(), int64_t{1}, std::multiplies<>());
}

// The only buffers torchvision's mobilenet_v2, resnet50 and vgg16 have; every other tensor is learned.
bool is_batch_norm_statistic(const std::string& name) {
  for (const std::string_view suffix : {".running_mean", ".running_var", ".num_batches_tracked"}) {
    if (name.size() >= suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0)
      return true;
  }
  return false;
}

void print_weights(const std::string& file) {
  const encoders::WeightsFile weights = encoders::inspect_weights(file);
  int64_t parameters = 0;
  int64_t statistics = 0;
  std::size_t name_width = 0;
  for (const encoders::TensorInfo& tensor : weights.tensors) {
    (is_batch_norm_statistic(tensor.name) ? statistics : parameters) += element_count(tensor.shape);
    name_width = std::max(name_width, tensor.name.size());
  }
  const auto field = [](const char* label) -> std::ostream& {
    return std::cout << std::left << std::setw(14) << label;
  };
  field("file") << file << '\n';
  field("format") << encoders::kWeightsFormat << " version " << encoders::kWeightsVersion << '\n';
  field("arch") << weights.arch << " (recorded)\n";
  const std::string detected = weights.detected_arch.empty()
                                   ? "none: the names and shapes match no architecture"
                                   : weights.detected_arch;
  field("detected arch") << detected << '\n';
  field("head classes") << weights.num_classes << '\n';
  field("tensors") << weights.tensors.size() << '\n';
  field("sha256") << weights.sha256 << " (of the tensors, verified)\n";
  field("parameters") << parameters << " (and " << statistics << " batch-norm statistics)\n\n";
  for (const encoders::TensorInfo& tensor : weights.tensors) {
    std::cout << std::left << std::setw(static_cast<int>(name_width) + 2) << tensor.name << std::setw(20)
              << shape_text(tensor.shape) << tensor.dtype << '\n';
  }
}

}  // namespace

void add_weights_command(CLI::App& app) {
  CLI::App* weights =
      app.add_subcommand("weights", "ILE weight files (scripts/convert_torchvision.py writes them)");
  weights->require_subcommand(1);

  auto file = std::make_shared<std::string>();
  CLI::App* inspect = weights->add_subcommand(
      "inspect",
      "Print what a weight file holds: architecture, head classes and every tensor's shape and dtype");
  inspect->add_option("FILE", *file, "ILE weight file")->required();
  inspect->callback([file] { print_weights(*file); });
}

}  // namespace ile::cli
