// The LibTorch networks against torchvision: the same seeded random weights and images must give the same
// logits and embeddings. tests/encoders/make_reference.py computes torchvision's side, so this test needs
// Debian's python3-torch and python3-torchvision and fails, never skips, without them.
#include <gtest/gtest.h>

#include "encoders/python_runner.h"
#include <torch/csrc/jit/serialization/pickle.h>
#include <torch/torch.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <iterator>
#include <sstream>
#include <string>
#include <vector>

#include "ile/data/temp_dir.h"
#include "ile/encoders/preprocess.h"
#include "ile/encoders/weights.h"

namespace {

namespace fs = std::filesystem;

constexpr double kTolerance = 1e-4;  // relative to the largest |torchvision| value (tests/numeric.h says why)
const std::vector<int> kSizes = {64, 224};
// channels_last is checked at the small size only: the layout, not the size, changes the kernels.
constexpr int kChannelsLastSize = 64;

using ile::testing::environment;
using ile::testing::quoted;
using ile::testing::run_python;

// torchvision's outputs for one image size, by the names make_reference.py gives them.
c10::impl::GenericDict read_reference(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  const std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  return torch::pickle_load(bytes).toGenericDict();
}

void expect_close(const std::string& what, const torch::Tensor& actual, const c10::IValue& expected_value) {
  const torch::Tensor expected = expected_value.toTensor();
  ASSERT_EQ(actual.sizes(), expected.sizes()) << what;
  const double difference = (actual - expected).abs().max().item<double>();
  std::cout << "[ parity   ] " << what << ": max |difference| " << difference << ", max |torchvision| "
            << expected.abs().max().item<double>() << '\n';
  EXPECT_LE(difference, kTolerance * expected.abs().max().item<double>()) << what;
}

// Backward through the network in train mode (batch statistics), as finetuning runs it: the gradient of
// sum(embedding * projection) with respect to the input images.
void expect_train_mode_gradients_close(ile::encoders::EncoderImpl& encoder, const fs::path& file,
                                       const std::string& at_size) {
  const c10::impl::GenericDict reference = read_reference(file);
  const torch::Tensor projection = reference.at("projection").toTensor();
  torch::AutoGradMode grad(true);
  encoder.train();
  for (const auto& [name, layout] : {std::pair{"input_grad", torch::MemoryFormat::Contiguous},
                                     std::pair{"input_grad_channels_last", torch::MemoryFormat::ChannelsLast}}) {
    ile::encoders::set_weight_layout(encoder, layout);
    const torch::Tensor images = reference.at("input").toTensor().contiguous(layout).detach().requires_grad_();
    const torch::Tensor gradient = torch::autograd::grad({(encoder.embed(images) * projection).sum()}, {images})[0];
    const torch::Tensor expected = reference.at(name).toTensor();
    const double difference = (gradient - expected).abs().max().item<double>();
    std::cout << "[ parity   ] " << at_size << " train-mode " << name << ": max |difference| " << difference
              << ", max |torchvision| " << expected.abs().max().item<double>() << '\n';
    EXPECT_LE(difference, kTolerance * expected.abs().max().item<double>()) << at_size << " " << name;
  }
  ile::encoders::set_weight_layout(encoder, torch::MemoryFormat::Contiguous);
  encoder.eval();
}

class Parity : public ::testing::TestWithParam<std::string> {
 protected:
  ile::TempDir scratch_{"ile-test-parity-" + GetParam()};
  const fs::path& directory_ = scratch_.path();
};

}  // namespace

TEST_P(Parity, MatchesTorchvision) {
  const std::string& arch = GetParam();
  const fs::path script =
      fs::path(environment("ILE_SOURCE_DIR")) / "tests" / "encoders" / "make_reference.py";
  std::string sizes;
  for (const int size : kSizes) sizes += " " + std::to_string(size);
  const std::string error = run_python(quoted(script.string()) + " --arch " + arch + " --seed 0 --out-dir " +
                                           quoted(directory_.string()) + " --sizes" + sizes +
                                           " --channels-last-sizes " + std::to_string(kChannelsLastSize),
                                       directory_ / "python.log");
  ASSERT_TRUE(error.empty()) << error;

  const fs::path weights = directory_ / "weights.pt";
  const ile::encoders::Encoder encoder = ile::encoders::load_encoder(weights);
  fs::remove(weights);  // vgg16's takes 528 MB
  encoder->eval();
  torch::NoGradGuard no_grad;
  for (const int size : kSizes) {
    const c10::impl::GenericDict reference =
        read_reference(directory_ / ("reference-" + std::to_string(size) + ".pt"));
    const std::string at_size = arch + " at " + std::to_string(size) + " px";
    const torch::Tensor input = reference.at("input").toTensor();
    expect_close(at_size + " logits", encoder->forward(input), reference.at("logits"));
    expect_close(at_size + " embedding", encoder->embed(input), reference.at("embedding"));
    if (size == kChannelsLastSize) {
      const torch::Tensor channels_last = input.contiguous(torch::MemoryFormat::ChannelsLast);
      expect_close(at_size + " channels_last logits", encoder->forward(channels_last),
                   reference.at("logits_channels_last"));
      expect_close(at_size + " channels_last embedding", encoder->embed(channels_last),
                   reference.at("embedding_channels_last"));
    }
  }
  // Last: train-mode passes change the running statistics.
  if (arch != "vgg16")
    expect_train_mode_gradients_close(*encoder, directory_ / ("gradient-" + std::to_string(kChannelsLastSize) + ".pt"),
                                      arch + " at " + std::to_string(kChannelsLastSize) + " px");
}

INSTANTIATE_TEST_SUITE_P(Networks, Parity, ::testing::Values("mobilenet_v2", "resnet50", "vgg16"),
                         [](const ::testing::TestParamInfo<std::string>& info) { return info.param; });
