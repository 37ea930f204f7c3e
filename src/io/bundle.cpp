#include "ile/io/bundle.h"

#include "hdf5_file.h"
#include "ile/encoders/preprocess.h"
#include "ile/io/atomic_file.h"

#include <torch/torch.h>
#include <unistd.h>

#include <stdexcept>

namespace ile::io {
namespace {

namespace fs = std::filesystem;

const nlohmann::json& value(const nlohmann::json& config, const std::string& section, const std::string& key) {
  static const nlohmann::json missing;
  if (!config.contains(section) || !config[section].contains(key)) return missing;
  return config[section][key];
}

template <typename T>
T get_or(const nlohmann::json& config, const std::string& section, const std::string& key, T fallback) {
  const nlohmann::json& v = value(config, section, key);
  if (v.is_null()) return fallback;
  if constexpr (std::is_same_v<T, std::string>) {
    return v.is_string() ? v.get<std::string>() : v.dump();
  } else if constexpr (std::is_same_v<T, bool>) {
    return v.is_boolean() ? v.get<bool>() : v.get<double>() != 0;  // CLI11 prints flags' defaults as 1 / 0
  } else {
    return v.get<T>();
  }
}

bool is_cnn(const std::string& kind) { return kind == "mobilenet_v2" || kind == "resnet50" || kind == "vgg16"; }

}  // namespace

descriptors::DescriptorConfig descriptor_config_from(const nlohmann::json& config) {
  descriptors::DescriptorConfig d;
  d.kind = get_or<std::string>(config, "descriptor", "kind", d.kind);
  d.size = get_or<int>(config, "descriptor", "size", d.size);
  d.vocabulary = get_or<std::string>(config, "descriptor", "vocabulary", "");
  d.encoder.input_size = get_or<int>(config, "encoder", "input_size", d.encoder.input_size);
  d.encoder.normalize = get_or<bool>(config, "encoder", "normalize", d.encoder.normalize);
  d.encoder.gap512 = get_or<bool>(config, "encoder", "gap512", d.encoder.gap512);
  d.encoder.channels_last = get_or<bool>(config, "encoder", "channels_last", d.encoder.channels_last);
  d.encoder.optimize_inference = get_or<bool>(config, "encoder", "optimize_inference", d.encoder.optimize_inference);
  d.encoder.batch_size = get_or<int>(config, "encoder", "batch_size", d.encoder.batch_size);
  d.encoder.seed = get_or<std::uint64_t>(config, "run", "seed", 0);
  return d;
}

memory::MemoryConfig memory_config_from(const nlohmann::json& config, const std::string& variant) {
  memory::MemoryConfig m;
  m.cap = variant.find("+d") != std::string::npos ? get_or<std::size_t>(config, "memory", "cap", 20) : 0;
  m.policy = memory::parse_policy(get_or<std::string>(config, "memory", "policy", "closest"));
  m.metric = memory::parse_metric(get_or<std::string>(config, "memory", "metric", "euclidean"));
  m.k = get_or<int>(config, "memory", "k", m.k);
  m.n_updates = get_or<int>(config, "memory", "n_updates", m.n_updates);
  const float unknown = get_or<float>(config, "memory", "unknown_distance", 0.0f);
  if (unknown > 0) m.unknown_distance = unknown;
  m.seed = get_or<std::uint64_t>(config, "run", "seed", 0);
  return m;
}

void write_bundle_memory(const fs::path& file, const memory::MemoryState& memory,
                         const std::vector<std::string>& label_names) {
  const std::string image = hdf5::translate_errors(file, "cannot write the bundle memory", [&] {
    hdf5::Writer out;
    out.attribute("/", "format", std::string(kBundleFormat) + "-memory");
    out.attribute("/", "version", std::int64_t{kBundleVersion});
    hdf5::write_memory_state(out, "/memory", memory);
    out.text("/labels.json", nlohmann::json(label_names).dump());
    return out.bytes();
  });
  write_file_atomically(file, image);
}

nlohmann::json export_bundle(const Checkpoint& checkpoint, const fs::path& out, const TorchScriptMaker& make_torchscript) {
  const descriptors::DescriptorConfig descriptor = descriptor_config_from(checkpoint.config);
  const memory::MemoryConfig memory = memory_config_from(checkpoint.config, checkpoint.variant);
  if (is_cnn(descriptor.kind) != !checkpoint.encoder_arch.empty())
    throw std::runtime_error("checkpoint: its config says descriptor " + descriptor.kind + " but its encoder disagrees");

  const fs::path building = out.string() + ".tmp." + std::to_string(::getpid());
  fs::remove_all(building);
  fs::create_directories(building);
  try {
    nlohmann::json manifest = {
        {"format", kBundleFormat},
        {"version", kBundleVersion},
        {"ile_version", ILE_VERSION},
        {"libtorch_version", std::to_string(TORCH_VERSION_MAJOR) + "." + std::to_string(TORCH_VERSION_MINOR) + "." +
                                 std::to_string(TORCH_VERSION_PATCH)},
        {"variant", checkpoint.variant},
        {"batches_learned", checkpoint.record.steps.size()},
        {"descriptor", {{"kind", descriptor.kind}, {"size", descriptor.size}}},
        {"memory",
         {{"metric", memory::metric_name(memory.metric)},
          {"k", memory.k},
          {"cap", memory.cap},
          {"policy", memory::policy_name(memory.policy)},
          {"n_updates", memory.n_updates},
          {"unknown_distance", memory.unknown_distance ? *memory.unknown_distance : 0.0f},
          {"seed", memory.seed}}},
        {"files", {{"memory", "memory.h5"}, {"labels", "labels.json"}}}};
    if (!descriptor.vocabulary.empty()) {
      fs::copy_file(descriptor.vocabulary, building / "vocabulary.yml");
      manifest["descriptor"]["vocabulary"] = "vocabulary.yml";
    }
    if (is_cnn(descriptor.kind)) {
      manifest["descriptor"]["encoder"] = {
          {"arch", checkpoint.encoder_arch},
          {"input_size", descriptor.encoder.input_size},
          {"normalize", descriptor.encoder.normalize},
          {"gap512", descriptor.encoder.gap512},
          {"channels_last", descriptor.encoder.channels_last},
          {"mean_rgb", encoders::kImageNetMean},
          {"std_rgb", encoders::kImageNetStd},
          {"input", "N x 3 x input_size x input_size float, RGB scaled to [0, 1], minus mean_rgb, over std_rgb"}};
      manifest["files"]["encoder"] = "encoder.pt";
      c10::Dict<std::string, at::Tensor> tensors;
      for (const auto& [name, tensor] : checkpoint.encoder_tensors)
        tensors.insert(name, tensor.dim() == 0 ? tensor : tensor.contiguous());
      c10::impl::GenericDict contents(c10::StringType::get(), c10::AnyType::get());
      contents.insert("arch", checkpoint.encoder_arch);
      contents.insert("gap512", descriptor.encoder.gap512);
      contents.insert("normalize", descriptor.encoder.normalize);
      contents.insert("tensors", tensors);
      const std::vector<char> pickled = torch::pickle_save(c10::IValue(contents));
      const fs::path tensors_file = building / "encoder-tensors.pt";
      write_file_atomically(tensors_file, std::string_view(pickled.data(), pickled.size()));
      make_torchscript(tensors_file, building / "encoder.pt");
      fs::remove(tensors_file);
      if (!fs::exists(building / "encoder.pt")) throw std::runtime_error("the TorchScript export wrote no encoder.pt");
    }
    write_bundle_memory(building / "memory.h5", checkpoint.memory, checkpoint.label_names);
    write_file_atomically(building / "labels.json", nlohmann::json({{"labels", checkpoint.label_names}}).dump(2) + "\n");
    write_file_atomically(building / "manifest.json", manifest.dump(2) + "\n");

    const fs::path previous = out.string() + ".old." + std::to_string(::getpid());
    if (fs::exists(out)) fs::rename(out, previous);
    fs::rename(building, out);
    fs::remove_all(previous);
    return manifest;
  } catch (...) {
    fs::remove_all(building);
    throw;
  }
}

}  // namespace ile::io
