#include "ile/encoders/weights.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/csrc/jit/serialization/pickle.h>
#include <torch/torch.h>

#include "ile/data/sha256.h"

#include <algorithm>

#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <unordered_map>
#include <unordered_set>
#include <utility>

namespace ile::encoders {
namespace {

namespace fs = std::filesystem;

using NamedTensors = std::vector<std::pair<std::string, torch::Tensor>>;

// The tensors of a weight file that passed the format checks.
struct WeightsContents {
  std::string arch;
  std::string sha256;
  std::vector<std::string> names;  // in file order
  std::unordered_map<std::string, torch::Tensor> tensors;
};

[[noreturn]] void fail(const fs::path& file, const std::string& what) {
  throw std::runtime_error(file.string() + ": " + what);
}

// As scripts/convert_torchvision.py's tensors_sha256: by name, each its name, NUL, shape "a,b", NUL, bytes.
std::string tensors_sha256(const WeightsContents& contents) {
  std::vector<std::string> names = contents.names;
  std::sort(names.begin(), names.end());
  data::Sha256 sha;
  for (const std::string& name : names) {
    const torch::Tensor tensor = contents.tensors.at(name).contiguous();
    std::string shape;
    for (const int64_t size : tensor.sizes()) shape += (shape.empty() ? "" : ",") + std::to_string(size);
    sha.add(name + '\0' + shape + '\0');
    sha.add(std::string_view(static_cast<const char*>(tensor.data_ptr()), tensor.nbytes()));
  }
  return sha.hex();
}

// c10::Error messages go on with a C++ backtrace.
std::string first_line(const std::string& text) { return text.substr(0, text.find('\n')); }

std::string shape_text(torch::IntArrayRef shape) {
  std::ostringstream text;
  text << shape;
  return text.str();
}

std::string dtype_name(torch::ScalarType type) {
  switch (type) {
    case torch::kFloat32:
      return "float32";
    case torch::kFloat64:
      return "float64";
    case torch::kFloat16:
      return "float16";
    case torch::kInt64:
      return "int64";
    default:
      return c10::toString(type);
  }
}

// torchvision's name of the Linear whose rows are the classes.
std::optional<std::string> head_weight_name(const std::string& arch) {
  static const std::map<std::string, std::string> names = {
      {"mobilenet_v2", "classifier.1.weight"}, {"resnet50", "fc.weight"}, {"vgg16", "classifier.6.weight"}};
  const auto found = names.find(arch);
  if (found == names.end()) return std::nullopt;
  return found->second;
}

// Rows of `arch`'s head in the file, or 0 if the file has no such matrix.
int64_t head_rows(const WeightsContents& contents, const std::string& arch) {
  const std::optional<std::string> head = head_weight_name(arch);
  if (!head) return 0;
  const auto found = contents.tensors.find(*head);
  if (found == contents.tensors.end() || found->second.dim() != 2) return 0;
  return found->second.size(0);
}

c10::IValue unpickle(const fs::path& file) {
  if (!fs::is_regular_file(file)) fail(file, fs::exists(file) ? "not a regular file" : "no such file");
  std::vector<char> bytes(fs::file_size(file));
  std::ifstream in(file, std::ios::binary);
  if (!in.read(bytes.data(), static_cast<std::streamsize>(bytes.size()))) fail(file, "cannot be read");
  try {
    return torch::pickle_load(bytes);
  } catch (const std::exception& error) {
    fail(file,
         "cannot be read as an ILE weight file (truncated, or not written by "
         "scripts/convert_torchvision.py): " +
             first_line(error.what()));
  }
}

c10::IValue dict_entry(const fs::path& file, const c10::impl::GenericDict& dict, const std::string& key) {
  const auto found = dict.find(key);
  if (found == dict.end()) fail(file, "not an ILE weight file: it has no \"" + key + "\" entry");
  return found->value();
}

WeightsContents read_weights(const fs::path& file) {
  const c10::IValue root = unpickle(file);
  if (!root.isGenericDict())
    fail(file, "not an ILE weight file: it holds a " + root.tagKind() + ", not a dict");
  const c10::impl::GenericDict dict = root.toGenericDict();

  const c10::IValue format = dict_entry(file, dict, "format");
  if (!format.isString() || format.toStringRef() != kWeightsFormat)
    fail(file, std::string("not an ILE weight file: \"format\" is not \"") + kWeightsFormat + "\"");
  const c10::IValue version = dict_entry(file, dict, "version");
  if (!version.isInt() || version.toInt() != kWeightsVersion)
    fail(file, "unsupported version " +
                   (version.isInt() ? std::to_string(version.toInt()) : version.tagKind()) +
                   ", this build reads version " + std::to_string(kWeightsVersion));
  const c10::IValue arch = dict_entry(file, dict, "arch");
  if (!arch.isString()) fail(file, "\"arch\" is a " + arch.tagKind() + ", not a string");
  const c10::IValue tensors = dict_entry(file, dict, "tensors");
  if (!tensors.isGenericDict()) fail(file, "\"tensors\" is a " + tensors.tagKind() + ", not a dict");

  WeightsContents contents;
  contents.arch = arch.toStringRef();
  for (const auto& entry : tensors.toGenericDict()) {
    if (!entry.key().isString())
      fail(file, "\"tensors\" has a " + entry.key().tagKind() + " key, not a name");
    const std::string& name = entry.key().toStringRef();
    if (!entry.value().isTensor()) fail(file, "tensor " + name + " is a " + entry.value().tagKind());
    contents.names.push_back(name);
    contents.tensors.emplace(name, entry.value().toTensor());
  }
  const c10::IValue sha256 = dict_entry(file, dict, "sha256");
  if (!sha256.isString()) fail(file, "\"sha256\" is a " + sha256.tagKind() + ", not a string");
  contents.sha256 = sha256.toStringRef();
  if (tensors_sha256(contents) != contents.sha256)
    fail(file, "the SHA-256 of its tensors differs from the one recorded: the file is damaged (convert it again)");
  return contents;
}

NamedTensors parameters_and_buffers(EncoderImpl& encoder) {
  NamedTensors tensors;
  for (const auto& parameter : encoder.named_parameters())
    tensors.emplace_back(parameter.key(), parameter.value());
  for (const auto& buffer : encoder.named_buffers()) tensors.emplace_back(buffer.key(), buffer.value());
  return tensors;
}

// What keeps the file from loading into a model with tensors `expected`, or nothing if it loads.
std::optional<std::string> first_mismatch(const NamedTensors& expected, const WeightsContents& contents) {
  std::unordered_set<std::string> expected_names;
  for (const auto& [name, tensor] : expected) {
    expected_names.insert(name);
    const auto found = contents.tensors.find(name);
    if (found == contents.tensors.end())
      return "missing tensor " + name + ", the model expects one of shape " + shape_text(tensor.sizes());
    if (found->second.sizes() != tensor.sizes())
      return "tensor " + name + " has shape " + shape_text(found->second.sizes()) + ", the model expects " +
             shape_text(tensor.sizes());
  }
  for (const std::string& name : contents.names)
    if (expected_names.count(name) == 0)
      return "unexpected tensor " + name + ", which the model does not have";
  return std::nullopt;
}

// Checks every tensor before copying any, so that a file that does not fit leaves the encoder as it was.
void copy_into(EncoderImpl& encoder, const WeightsContents& contents, const fs::path& file) {
  if (contents.arch != encoder.arch())
    fail(file, "holds " + contents.arch + " weights, the model is a " + encoder.arch());
  const NamedTensors targets = parameters_and_buffers(encoder);
  if (const std::optional<std::string> mismatch = first_mismatch(targets, contents)) fail(file, *mismatch);
  torch::NoGradGuard no_grad;
  for (const auto& [name, target] : targets) target.copy_(contents.tensors.at(name));
}

// make_encoder draws its random initialisation from the global generator: restoring its state keeps
// inspecting a file from changing what a later seeded make_encoder builds.
Encoder make_encoder_keeping_seed(const std::string& arch, int64_t num_classes) {
  at::Generator generator = at::detail::getDefaultCPUGenerator();
  const torch::Tensor state = generator.get_state();
  EncoderOptions options;
  options.num_classes = num_classes;
  Encoder encoder = make_encoder(arch, options);
  generator.set_state(state);
  return encoder;
}

// The recorded architecture is tried first, so that a correct file builds one network; an architecture
// whose head the file lacks is skipped without building it (vgg16 alone has 138M parameters).
std::string detect_arch(const WeightsContents& contents) {
  std::vector<std::string> candidates = {contents.arch};
  for (const std::string& arch : encoder_archs())
    if (arch != contents.arch) candidates.push_back(arch);
  for (const std::string& arch : candidates) {
    const int64_t rows = head_rows(contents, arch);
    if (rows == 0) continue;
    const Encoder encoder = make_encoder_keeping_seed(arch, rows);
    if (!first_mismatch(parameters_and_buffers(*encoder), contents)) return arch;
  }
  return "";
}

}  // namespace

WeightsFile inspect_weights(const fs::path& file) {
  const WeightsContents contents = read_weights(file);
  WeightsFile weights;
  weights.arch = contents.arch;
  weights.detected_arch = detect_arch(contents);
  weights.num_classes =
      head_rows(contents, weights.detected_arch.empty() ? contents.arch : weights.detected_arch);
  weights.sha256 = contents.sha256;
  for (const std::string& name : contents.names) {
    const torch::Tensor& tensor = contents.tensors.at(name);
    weights.tensors.push_back({name, tensor.sizes().vec(), dtype_name(tensor.scalar_type())});
  }
  return weights;
}

void load_weights(EncoderImpl& encoder, const fs::path& file) {
  copy_into(encoder, read_weights(file), file);
}

Encoder load_encoder(const fs::path& file, const EncoderOptions& options) {
  const WeightsContents contents = read_weights(file);
  if (!is_encoder_arch(contents.arch)) fail(file, "unknown architecture " + contents.arch);
  EncoderOptions file_options = options;
  file_options.num_classes = head_rows(contents, contents.arch);
  if (file_options.num_classes == 0)
    fail(file, "missing tensor " + *head_weight_name(contents.arch) + ", the head of " + contents.arch);
  Encoder encoder = make_encoder(contents.arch, file_options);
  copy_into(*encoder, contents, file);
  return encoder;
}

}  // namespace ile::encoders
