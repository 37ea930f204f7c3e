// ILE weight files: scripts/convert_torchvision.py's output read back, and every way a file can be wrong.
#include <gtest/gtest.h>

#include "encoders/python_runner.h"
#include <torch/torch.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "ile/data/temp_dir.h"
#include "ile/encoders/weights.h"

namespace {

namespace fs = std::filesystem;
using ile::encoders::Encoder;
using ile::encoders::inspect_weights;
using ile::encoders::load_encoder;
using ile::encoders::load_weights;
using ile::encoders::make_encoder;
using ile::encoders::WeightsFile;

using ile::testing::environment;
using ile::testing::quoted;
using ile::testing::run_python;

// Writes the files the tests read from `converted`, a random mobilenet_v2 written by the converter:
// sums.txt with every tensor's sum as Python computes it, foreign files, and ILE files with a tensor
// too few or too many, of a later version, or with a tensor changed after its SHA-256 was taken.
constexpr const char* kMakeVariantsScript = R"(
import sys
from pathlib import Path

import torch

directory, scripts = Path(sys.argv[1]), sys.argv[2]
sys.path.insert(0, scripts)
import convert_torchvision

original = torch.load(directory / "mobilenet_v2.pt")
tensors = original["tensors"]
with open(directory / "sums.txt", "w") as sums:
    for name, tensor in tensors.items():
        sums.write(f"{name} {tensor.double().sum().item()!r}\n")
torch.save(torch.zeros(3), directory / "plain-tensor.pt")
torch.save({"arch": "mobilenet_v2", "tensors": tensors}, directory / "no-format.pt")
torch.save(convert_torchvision.build_model("mobilenet_v2", 0).state_dict(), directory / "state-dict.pt")
torch.save(dict(original, version=3), directory / "version-3.pt")
(directory / "sha256.txt").write_text(original["sha256"])
changed = dict(original, tensors=dict(tensors, **{"features.0.0.weight": tensors["features.0.0.weight"] + 1e-3}))
torch.save(changed, directory / "changed-tensor.pt")
missing = dict(tensors)
del missing["features.1.conv.1.weight"]
convert_torchvision.write_weights("mobilenet_v2", missing, directory / "missing-tensor.pt")
extra = dict(tensors, **{"classifier.2.weight": torch.zeros(10, 1000)})
convert_torchvision.write_weights("mobilenet_v2", extra, directory / "extra-tensor.pt")
)";

class WeightFiles : public ::testing::Test {
 protected:
  // Python takes seconds to start: the files are written once for the whole suite.
  static void SetUpTestSuite() {
    scratch_ = std::make_unique<ile::TempDir>("ile-test-weights");
    directory_ = scratch_->path();
    try {
      setup_error_ = write_files();
    } catch (const std::exception& error) {
      setup_error_ = error.what();
    }
  }
  static void TearDownTestSuite() { scratch_.reset(); }
  void SetUp() override {
    if (!setup_error_.empty()) GTEST_FAIL() << setup_error_;
  }

  static fs::path file(const std::string& name) { return directory_ / name; }

  // Every tensor's sum as Python computed it, by name.
  static std::map<std::string, double> python_sums() {
    std::map<std::string, double> sums;
    std::ifstream in(file("sums.txt"));
    std::string name;
    double sum = 0;
    while (in >> name >> sum) sums[name] = sum;
    return sums;
  }

 private:
  static std::string write_files() {
    const fs::path scripts = fs::path(environment("ILE_SOURCE_DIR")) / "scripts";
    const std::string converter = quoted((scripts / "convert_torchvision.py").string());
    const fs::path log = directory_ / "python.log";
    std::string error = run_python(
        converter + " --arch mobilenet_v2 --random-seed 0 --out " + quoted(file("mobilenet_v2.pt").string()),
        log);
    if (error.empty()) {
      error = run_python(converter + " --arch mobilenet_v2 --random-seed 0 --num-classes 10 --out " +
                             quoted(file("mobilenet_v2-10.pt").string()),
                         log);
    }
    if (error.empty()) {
      std::ofstream(file("make_variants.py")) << kMakeVariantsScript;
      error = run_python(quoted(file("make_variants.py").string()) + " " + quoted(directory_.string()) + " " +
                             quoted(scripts.string()),
                         log);
    }
    return error;
  }

  static inline std::unique_ptr<ile::TempDir> scratch_;
  static inline fs::path directory_;
  static inline std::string setup_error_;
};

std::vector<std::pair<std::string, torch::Tensor>> parameters_and_buffers(const Encoder& encoder) {
  std::vector<std::pair<std::string, torch::Tensor>> tensors;
  for (const auto& item : encoder->named_parameters()) tensors.emplace_back(item.key(), item.value());
  for (const auto& item : encoder->named_buffers()) tensors.emplace_back(item.key(), item.value());
  return tensors;
}

// Expects `action` to throw a one-line std::runtime_error that mentions every one of `parts`.
template <typename Action>
void expect_error_mentioning(Action action, const std::vector<std::string>& parts) {
  try {
    action();
  } catch (const std::runtime_error& error) {
    const std::string message = error.what();
    EXPECT_EQ(message.find('\n'), std::string::npos) << message;
    for (const std::string& part : parts)
      EXPECT_NE(message.find(part), std::string::npos) << "\"" << part << "\" is not in: " << message;
    return;
  }
  ADD_FAILURE() << "no std::runtime_error mentioning " << parts.front();
}

void expect_unreadable(const fs::path& file) {
  expect_error_mentioning([&] { inspect_weights(file); }, {file.string()});
  expect_error_mentioning([&] { load_encoder(file); }, {file.string()});
  expect_error_mentioning([&] { load_weights(*make_encoder("mobilenet_v2"), file); }, {file.string()});
}

}  // namespace

TEST_F(WeightFiles, InspectDescribesAConvertedFile) {
  const WeightsFile weights = inspect_weights(file("mobilenet_v2.pt"));
  EXPECT_EQ(weights.arch, "mobilenet_v2");
  EXPECT_EQ(weights.detected_arch, "mobilenet_v2");
  EXPECT_EQ(weights.num_classes, 1000);
  const auto expected = parameters_and_buffers(make_encoder("mobilenet_v2"));
  ASSERT_EQ(weights.tensors.size(), expected.size());
  EXPECT_EQ(weights.tensors.size(), python_sums().size());
  EXPECT_EQ(weights.tensors.front().name, "features.0.0.weight");
  EXPECT_EQ(weights.tensors.front().shape, (std::vector<int64_t>{32, 3, 3, 3}));
  EXPECT_EQ(weights.tensors.front().dtype, "float32");
  for (const auto& tensor : weights.tensors) {
    if (tensor.name == "features.0.1.num_batches_tracked") EXPECT_EQ(tensor.dtype, "int64");
    if (tensor.name == "classifier.1.weight") EXPECT_EQ(tensor.shape, (std::vector<int64_t>{1000, 1280}));
  }
}

TEST_F(WeightFiles, LoadedTensorsEqualPythons) {
  const Encoder encoder = make_encoder("mobilenet_v2");
  load_weights(*encoder, file("mobilenet_v2.pt"));
  const std::map<std::string, double> sums = python_sums();
  for (const auto& [name, tensor] : parameters_and_buffers(encoder)) {
    ASSERT_EQ(sums.count(name), 1u) << name;
    const double sum = tensor.to(torch::kFloat64).sum().item<double>();
    EXPECT_NEAR(sum, sums.at(name), 1e-9 * (1 + std::abs(sums.at(name)))) << name;
  }
}

TEST_F(WeightFiles, LoadEncoderTakesTheHeadSizeFromTheFile) {
  const WeightsFile weights = inspect_weights(file("mobilenet_v2-10.pt"));
  EXPECT_EQ(weights.detected_arch, "mobilenet_v2");
  EXPECT_EQ(weights.num_classes, 10);
  const Encoder encoder = load_encoder(file("mobilenet_v2-10.pt"));
  EXPECT_EQ(encoder->arch(), "mobilenet_v2");
  EXPECT_EQ(encoder->num_classes(), 10);
}

TEST_F(WeightFiles, InspectLeavesTheGlobalSeedAlone) {
  torch::manual_seed(3);
  const torch::Tensor expected = make_encoder("mobilenet_v2")->head()->weight.clone();
  torch::manual_seed(3);
  inspect_weights(file("mobilenet_v2.pt"));
  EXPECT_TRUE(torch::equal(make_encoder("mobilenet_v2")->head()->weight, expected));
}

TEST_F(WeightFiles, MissingFile) { expect_unreadable(file("no-such-file.pt")); }

TEST_F(WeightFiles, TruncatedFile) {
  const fs::path truncated = file("truncated.pt");
  fs::copy_file(file("mobilenet_v2.pt"), truncated, fs::copy_options::overwrite_existing);
  fs::resize_file(truncated, fs::file_size(truncated) / 2);
  expect_unreadable(truncated);
}

TEST_F(WeightFiles, RandomBytes) {
  const fs::path random = file("random.pt");
  std::mt19937 generator(7);
  std::ofstream out(random, std::ios::binary);
  for (int i = 0; i < 100000; ++i) out.put(static_cast<char>(generator()));
  out.close();
  expect_unreadable(random);
}

TEST_F(WeightFiles, ForeignTorchFiles) {
  expect_unreadable(file("plain-tensor.pt"));
  expect_error_mentioning([&] { inspect_weights(file("no-format.pt")); },
                          {file("no-format.pt").string(), "format"});
  expect_unreadable(file("state-dict.pt"));
  expect_error_mentioning([&] { inspect_weights(file("version-3.pt")); },
                          {file("version-3.pt").string(), "3"});
}

// The converter records the SHA-256 of the tensors; ILE recomputes it and refuses a file whose tensors
// changed, whether by a flipped byte or by an edit that kept the file readable.
TEST_F(WeightFiles, DamagedTensorsAreRefused) {
  std::ifstream recorded(file("sha256.txt"));
  std::string sha256;
  recorded >> sha256;
  EXPECT_EQ(inspect_weights(file("mobilenet_v2.pt")).sha256, sha256);
  expect_error_mentioning([&] { inspect_weights(file("changed-tensor.pt")); },
                          {file("changed-tensor.pt").string(), "SHA-256"});

  const fs::path flipped = file("flipped.pt");
  fs::copy_file(file("mobilenet_v2.pt"), flipped, fs::copy_options::overwrite_existing);
  {
    std::fstream bytes(flipped, std::ios::in | std::ios::out | std::ios::binary);
    const auto middle = static_cast<std::streamoff>(fs::file_size(flipped) * 6 / 10);  // inside the tensor data
    for (std::streamoff i = 0; i < 4; ++i) {
      bytes.seekg(middle + i);
      const char c = static_cast<char>(bytes.get() ^ 0x20);
      bytes.seekp(middle + i);
      bytes.put(c);
    }
  }
  expect_error_mentioning([&] { load_encoder(flipped); }, {flipped.string(), "SHA-256"});
}

TEST_F(WeightFiles, ShapeMismatchNamesTheTensor) {
  const fs::path ten_classes = file("mobilenet_v2-10.pt");
  const Encoder encoder = make_encoder("mobilenet_v2");
  const torch::Tensor before = encoder->head()->weight.clone();
  expect_error_mentioning([&] { load_weights(*encoder, ten_classes); },
                          {ten_classes.string(), "classifier.1.weight", "[10, 1280]", "[1000, 1280]"});
  EXPECT_TRUE(torch::equal(encoder->head()->weight, before)) << "a failed load changed the model";
  encoder->set_num_classes(10);
  load_weights(*encoder, ten_classes);
}

TEST_F(WeightFiles, MissingTensor) {
  const fs::path missing = file("missing-tensor.pt");
  expect_error_mentioning([&] { load_weights(*make_encoder("mobilenet_v2"), missing); },
                          {missing.string(), "missing tensor features.1.conv.1.weight"});
  expect_error_mentioning([&] { load_encoder(missing); }, {missing.string(), "features.1.conv.1.weight"});
  EXPECT_EQ(inspect_weights(missing).detected_arch, "");
}

TEST_F(WeightFiles, ExtraTensor) {
  const fs::path extra = file("extra-tensor.pt");
  expect_error_mentioning([&] { load_weights(*make_encoder("mobilenet_v2"), extra); },
                          {extra.string(), "unexpected tensor classifier.2.weight"});
  const WeightsFile weights = inspect_weights(extra);
  EXPECT_EQ(weights.arch, "mobilenet_v2");
  EXPECT_EQ(weights.detected_arch, "");
  EXPECT_EQ(weights.tensors.size(), python_sums().size() + 1);
}
