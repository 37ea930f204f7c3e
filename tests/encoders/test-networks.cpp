#include "ile/encoders/encoder.h"
#include "ile/encoders/vgg.h"
#include "numeric.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace ile::encoders {
namespace {

// What torchvision's definition of each architecture implies.
struct ArchSpec {
  int64_t parameters;  // with 1000 classes
  int64_t embedding_dim;
  std::string head_name;  // of the head's parameters, without ".weight"
  double head_dropout;
  int64_t image_side;          // small enough for fast forwards, large enough for every pooling
  double new_head_weight_std;  // of torchvision's head initialisation
  bool new_head_bias_zero;
};

const ArchSpec& spec(const std::string& arch) {
  // resnet50 keeps Linear's default initialisation: uniform in +-1/sqrt(fan_in), std 1/sqrt(3 fan_in).
  static const std::map<std::string, ArchSpec> specs = {
      {"mobilenet_v2", {3'504'872, 1280, "classifier.1", 0.2, 64, 0.01, true}},
      {"resnet50", {25'557'032, 2048, "fc", 0.0, 64, 1.0 / std::sqrt(3.0 * 2048), false}},
      {"vgg16", {138'357'544, 4096, "classifier.6", 0.5, 32, 0.01, true}},
  };
  return specs.at(arch);
}

std::string shape_text(const torch::Tensor& tensor) {
  std::string text = "[";
  for (int64_t d = 0; d < tensor.dim(); ++d) text += (d ? "," : "") + std::to_string(tensor.size(d));
  return text + "]";
}

// Named parameters and buffers in Python's state_dict order: each module's own parameters, then its own
// buffers, modules in pre-order.
std::vector<std::pair<std::string, torch::Tensor>> state_dict(const torch::nn::Module& module) {
  std::vector<std::pair<std::string, torch::Tensor>> entries;
  for (const auto& child : module.named_modules()) {
    const std::string prefix = child.key().empty() ? "" : child.key() + ".";
    for (const auto& parameter : child.value()->named_parameters(/*recurse=*/false)) {
      entries.emplace_back(prefix + parameter.key(), parameter.value());
    }
    for (const auto& buffer : child.value()->named_buffers(/*recurse=*/false)) {
      entries.emplace_back(prefix + buffer.key(), buffer.value());
    }
  }
  return entries;
}

std::vector<std::string> state_dict_names(const torch::nn::Module& module) {
  std::vector<std::string> names;
  for (const auto& [name, tensor] : state_dict(module)) names.push_back(name);
  return names;
}

// One entry of torchvision's state_dict: name, shape as "[a,b]", and the sum of its values (a fingerprint).
struct ReferenceEntry {
  std::string name;
  std::string shape;
  double sum;
};

std::string python() {
  const char* configured = std::getenv("ILE_PYTHON");
  return configured && *configured ? configured : "/usr/bin/python3";
}

// torchvision's state_dict of every arch, each built right after torch.manual_seed(0), from one Python run.
const std::map<std::string, std::vector<ReferenceEntry>>& torchvision_states() {
  static const std::map<std::string, std::vector<ReferenceEntry>> states = [] {
    const std::string script =
        "import sys, torch, torchvision\n"
        "for arch in sys.argv[1:]:\n"
        "    torch.manual_seed(0)\n"
        "    for name, t in getattr(torchvision.models, arch)().state_dict().items():\n"
        "        shape = \"[\" + \",\".join(str(d) for d in t.shape) + \"]\"\n"
        "        print(arch, name, shape, repr(t.double().sum().item()))\n";
    std::string command = python() + " -c '" + script + "'";
    for (const std::string& arch : encoder_archs()) command += " " + arch;
    FILE* pipe = popen(command.c_str(), "r");
    if (!pipe) throw std::runtime_error("cannot run " + command);
    std::string output;
    char buffer[4096];
    while (std::fgets(buffer, sizeof buffer, pipe)) output += buffer;
    if (pclose(pipe) != 0) throw std::runtime_error("torchvision reference failed: " + command);

    std::map<std::string, std::vector<ReferenceEntry>> parsed;
    std::istringstream lines(output);
    std::string arch;
    ReferenceEntry entry;
    while (lines >> arch >> entry.name >> entry.shape >> entry.sum) parsed[arch].push_back(entry);
    return parsed;
  }();
  return states;
}

EncoderOptions options(int64_t num_classes, bool vgg_gap512 = false) {
  EncoderOptions options;
  options.num_classes = num_classes;
  options.vgg_gap512 = vgg_gap512;
  return options;
}

torch::Tensor images(int64_t batch, int64_t side) { return torch::randn({batch, 3, side, side}); }

// As pytorch's test/cpp/api does: every test starts from the same global seed.
class SeededTest : public ::testing::Test {
 protected:
  void SetUp() override { torch::manual_seed(0); }
};

class ArchTest : public SeededTest, public ::testing::WithParamInterface<std::string> {};

TEST_P(ArchTest, CountsTorchvisionParametersAndSplitsOffTheHead) {
  const Encoder encoder = make_encoder(GetParam());
  EXPECT_EQ(encoder->arch(), GetParam());
  EXPECT_EQ(encoder->num_classes(), 1000);
  EXPECT_EQ(encoder->head_dropout(), spec(GetParam()).head_dropout);

  int64_t total = 0;
  for (const torch::Tensor& parameter : encoder->parameters()) total += parameter.numel();
  EXPECT_EQ(total, spec(GetParam()).parameters);

  const torch::nn::Linear& head = encoder->head();
  const std::vector<torch::Tensor> backbone = encoder->backbone_parameters();
  EXPECT_EQ(backbone.size() + 2, encoder->parameters().size());
  int64_t backbone_total = 0;
  for (const torch::Tensor& parameter : backbone) {
    EXPECT_FALSE(parameter.is_same(head->weight) || parameter.is_same(head->bias));
    backbone_total += parameter.numel();
  }
  EXPECT_EQ(backbone_total + head->weight.numel() + head->bias.numel(), total);
  EXPECT_TRUE(encoder->named_parameters().contains(spec(GetParam()).head_name + ".weight"));
}

TEST_P(ArchTest, StateMatchesTorchvisionNamesShapesAndSeededInitialisation) {
  const std::vector<ReferenceEntry>& expected = torchvision_states().at(GetParam());
  const std::vector<std::pair<std::string, torch::Tensor>> actual = state_dict(*make_encoder(GetParam()));
  ASSERT_EQ(actual.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const auto& [name, tensor] = actual[i];
    ASSERT_EQ(name, expected[i].name) << "entry " << i;
    ASSERT_EQ(shape_text(tensor), expected[i].shape) << name;
    // The same seed draws the same values only if modules are built and initialised in torchvision's order.
    EXPECT_NEAR(tensor.sum(torch::kDouble).item<double>(), expected[i].sum,
                1e-6 * (1 + std::abs(expected[i].sum)))
        << name;
  }
}

TEST_P(ArchTest, EmbedsAndClassifiesContiguousAndChannelsLastImages) {
  const Encoder encoder = make_encoder(GetParam(), options(10));
  encoder->eval();
  torch::NoGradGuard no_grad;
  const torch::Tensor batch = images(2, spec(GetParam()).image_side);

  const torch::Tensor embedding = encoder->embed(batch);
  EXPECT_EQ(encoder->embedding_dim(), spec(GetParam()).embedding_dim);
  EXPECT_EQ(embedding.sizes(), torch::IntArrayRef({2, spec(GetParam()).embedding_dim}));
  EXPECT_EQ(embedding.scalar_type(), torch::kFloat);
  const torch::Tensor logits = encoder->forward(batch);
  EXPECT_EQ(logits.sizes(), torch::IntArrayRef({2, 10}));
  // In eval mode the head's dropout is the identity.
  EXPECT_TRUE(testing::equal_up_to_rounding(logits, encoder->head()->forward(encoder->head_input(batch))));

  const torch::Tensor channels_last = batch.contiguous(torch::MemoryFormat::ChannelsLast);
  EXPECT_TRUE(testing::equal_up_to_rounding(encoder->embed(channels_last), embedding));
  EXPECT_TRUE(testing::equal_up_to_rounding(encoder->forward(channels_last), logits));
}

TEST_P(ArchTest, ResizingTheHeadKeepsOldRowsAndInitialisesNewOnesAsTorchvision) {
  const Encoder encoder = make_encoder(GetParam(), options(10));
  const torch::Tensor old_weight = encoder->head()->weight.detach().clone();
  const torch::Tensor old_bias = encoder->head()->bias.detach().clone();
  const std::vector<std::string> names_before = state_dict_names(*encoder);

  encoder->set_num_classes(50);
  ASSERT_EQ(encoder->num_classes(), 50);
  const torch::Tensor grown_weight = encoder->head()->weight.detach();
  const torch::Tensor grown_bias = encoder->head()->bias.detach();
  EXPECT_TRUE(torch::equal(grown_weight.narrow(0, 0, 10), old_weight));
  EXPECT_TRUE(torch::equal(grown_bias.narrow(0, 0, 10), old_bias));
  const torch::Tensor new_weight = grown_weight.narrow(0, 10, 40);
  const torch::Tensor new_bias = grown_bias.narrow(0, 10, 40);
  const double expected_std = spec(GetParam()).new_head_weight_std;
  EXPECT_NEAR(new_weight.std().item<double>(), expected_std, 0.05 * expected_std);
  EXPECT_NEAR(new_weight.mean().item<double>(), 0.0, 0.05 * expected_std);
  EXPECT_EQ(torch::count_nonzero(new_bias).item<int64_t>() == 0, spec(GetParam()).new_head_bias_zero);

  // The new head takes the old one's place: same names, same order.
  EXPECT_EQ(state_dict_names(*encoder), names_before);
  EXPECT_TRUE(
      encoder->named_parameters()[spec(GetParam()).head_name + ".weight"].is_same(encoder->head()->weight));

  encoder->set_num_classes(4);
  ASSERT_EQ(encoder->num_classes(), 4);
  EXPECT_TRUE(torch::equal(encoder->head()->weight.detach(), old_weight.narrow(0, 0, 4)));
  EXPECT_TRUE(torch::equal(encoder->head()->bias.detach(), old_bias.narrow(0, 0, 4)));
  encoder->eval();
  torch::NoGradGuard no_grad;
  EXPECT_EQ(encoder->forward(images(1, spec(GetParam()).image_side)).sizes(), torch::IntArrayRef({1, 4}));
}

TEST_P(ArchTest, BackpropagatesThroughBackboneAndHeadInTrainingMode) {
  const Encoder encoder = make_encoder(GetParam(), options(10));
  encoder->train();
  const torch::Tensor logits = encoder->forward(images(2, spec(GetParam()).image_side));
  torch::nn::functional::cross_entropy(logits, torch::tensor({1, 7})).backward();
  for (const auto& parameter : encoder->named_parameters()) {
    const torch::Tensor& gradient = parameter.value().grad();
    ASSERT_TRUE(gradient.defined()) << parameter.key();
    // A NaN or infinity anywhere makes the sum non-finite.
    EXPECT_TRUE(std::isfinite(gradient.sum().item<double>())) << parameter.key();
  }
  EXPECT_GT(encoder->head()->weight.grad().abs().sum().item<double>(), 0);
  EXPECT_GT(encoder->backbone_parameters().front().grad().abs().sum().item<double>(), 0);
}

// A retrain beside other work draws from a generator of its own: in the default's state, it makes what the default
// would have (new head rows, dropout masks) and ends in the state the default would be in, whatever else draws
// from the default meanwhile.
TEST_P(ArchTest, AGeneratorOfItsOwnDrawsWhatTheDefaultWouldHave) {
  const torch::Tensor batch = images(2, spec(GetParam()).image_side);
  torch::manual_seed(1);
  const Encoder with_default = make_encoder(GetParam(), options(10));
  torch::manual_seed(1);
  const Encoder with_own = make_encoder(GetParam(), options(10));

  at::Generator default_generator = at::detail::getDefaultCPUGenerator();
  torch::manual_seed(5);
  const torch::Tensor start = default_generator.get_state();
  with_default->set_num_classes(50);
  with_default->train();
  const torch::Tensor expected = with_default->forward(batch);
  const torch::Tensor expected_end = default_generator.get_state();
  EXPECT_FALSE(torch::equal(expected_end, start));

  at::Generator own = at::detail::createCPUGenerator();
  own.set_state(start);
  with_own->set_generator(own);
  torch::manual_seed(99);
  with_own->set_num_classes(50);
  with_own->train();
  torch::rand({1000});  // another draw from the default
  const torch::Tensor got = with_own->forward(batch);
  EXPECT_TRUE(torch::equal(with_own->head()->weight, with_default->head()->weight));
  EXPECT_TRUE(torch::equal(with_own->head()->bias, with_default->head()->bias));
  EXPECT_TRUE(torch::equal(got, expected));
  EXPECT_TRUE(torch::equal(own.get_state(), expected_end));
}

INSTANTIATE_TEST_SUITE_P(Encoders, ArchTest, ::testing::ValuesIn(encoder_archs()),
                         [](const ::testing::TestParamInfo<std::string>& info) { return info.param; });

using Vgg16Gap512Test = SeededTest;

TEST_F(Vgg16Gap512Test, EmbedsPooledConvFeaturesButClassifiesThroughFc7) {
  const Encoder encoder = make_encoder("vgg16", options(10, /*vgg_gap512=*/true));
  encoder->eval();
  torch::NoGradGuard no_grad;
  const torch::Tensor batch = images(1, 32);

  EXPECT_EQ(encoder->embedding_dim(), 512);
  const torch::Tensor pooled_features = torch::adaptive_avg_pool2d(
      std::dynamic_pointer_cast<Vgg16Impl>(encoder)->features->forward(batch), {1, 1});
  EXPECT_TRUE(testing::equal_up_to_rounding(encoder->embed(batch), pooled_features.flatten(1)));
  const torch::Tensor fc7 = encoder->head_input(batch);
  EXPECT_EQ(fc7.sizes(), torch::IntArrayRef({1, 4096}));
  EXPECT_TRUE(testing::equal_up_to_rounding(encoder->forward(batch), encoder->head()->forward(fc7)));
}

using EncoderFactoryTest = SeededTest;

TEST_F(EncoderFactoryTest, KnowsExactlyTheThreeArchs) {
  EXPECT_EQ(encoder_archs(), (std::vector<std::string>{"mobilenet_v2", "resnet50", "vgg16"}));
  for (const std::string& arch : encoder_archs()) EXPECT_TRUE(is_encoder_arch(arch));
  EXPECT_FALSE(is_encoder_arch("resnet18"));
  EXPECT_FALSE(is_encoder_arch(""));
}

TEST_F(EncoderFactoryTest, UnknownArchThrowsListingTheValidOnes) {
  try {
    make_encoder("resnet18");
    FAIL() << "no exception for an unknown arch";
  } catch (const std::invalid_argument& error) {
    const std::string message = error.what();
    EXPECT_NE(message.find("resnet18"), std::string::npos) << message;
    for (const std::string& arch : encoder_archs())
      EXPECT_NE(message.find(arch), std::string::npos) << message;
  }
}

TEST_F(EncoderFactoryTest, RejectsEmptyHeadsAndNonImageInput) {
  EXPECT_THROW(make_encoder("mobilenet_v2", options(0)), std::invalid_argument);
  const Encoder encoder = make_encoder("mobilenet_v2", options(3));
  EXPECT_THROW(encoder->set_num_classes(0), std::invalid_argument);
  EXPECT_EQ(encoder->num_classes(), 3);
  EXPECT_THROW(encoder->embed(torch::randn({1, 1, 32, 32})), std::invalid_argument);
  EXPECT_THROW(encoder->embed(torch::randn({1, 3, 32, 32}, torch::kDouble)), std::invalid_argument);
  EXPECT_THROW(encoder->forward(torch::randn({3, 32, 32})), std::invalid_argument);
}

}  // namespace
}  // namespace ile::encoders

// The graph optimised for inference equals the eval embedding, for each network that has one.
// The folded BatchNorms and fused post-ops round differently from the eager network.
using OptimizedEmbedding = ::testing::TestWithParam<std::string>;
using ile::testing::equal_up_to_rounding;

TEST_P(OptimizedEmbedding, EqualsTheEvalEmbeddingOfACalibratedNetwork) {
  torch::manual_seed(0);
  const ile::encoders::Encoder encoder = ile::encoders::make_encoder(GetParam());
  const torch::Tensor images = torch::rand({4, 3, 64, 64});
  {
    // Train-mode passes give the BatchNorms non-trivial statistics, so that folding them is really tested.
    torch::NoGradGuard no_grad;
    encoder->train();
    for (int i = 0; i < 3; ++i) encoder->forward(images);
  }
  encoder->eval();
  c10::InferenceMode inference;
  const torch::Tensor expected = encoder->embed(images);
  const auto optimized = encoder->optimized_embedding();
  ASSERT_TRUE(optimized);
  for (const torch::Tensor& input : {images, images.contiguous(at::MemoryFormat::ChannelsLast)})
    EXPECT_TRUE(equal_up_to_rounding(optimized(input), expected));
}

// Every input shape gets its own oneDNN primitives, of which only the most recent few are kept.
TEST_P(OptimizedEmbedding, HandlesManyInputShapes) {
  torch::manual_seed(0);
  const ile::encoders::Encoder encoder = ile::encoders::make_encoder(GetParam());
  encoder->eval();
  c10::InferenceMode inference;
  const auto optimized = encoder->optimized_embedding();
  ASSERT_TRUE(optimized);
  const torch::Tensor images = torch::rand({6, 3, 48, 48});
  for (const int64_t count : {6, 1, 5, 2, 4, 3, 6}) {
    SCOPED_TRACE(std::to_string(count) + " images");
    const torch::Tensor batch = images.slice(0, 0, count);
    EXPECT_TRUE(equal_up_to_rounding(optimized(batch), encoder->embed(batch)));
  }
  const torch::Tensor larger = torch::rand({2, 3, 80, 64});
  EXPECT_TRUE(equal_up_to_rounding(optimized(larger), encoder->embed(larger)));
}

INSTANTIATE_TEST_SUITE_P(Networks, OptimizedEmbedding, ::testing::Values("mobilenet_v2", "resnet50"));

TEST(OptimizedEmbedding, Vgg16HasNone) { EXPECT_FALSE(ile::encoders::make_encoder("vgg16")->optimized_embedding()); }
