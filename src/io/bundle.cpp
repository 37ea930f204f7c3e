#include "ile/io/bundle.h"

#include "hdf5_file.h"
#include "ile/data/sha256.h"
#include "ile/encoders/preprocess.h"
#include "ile/io/atomic_file.h"
#include "ile/io/output.h"
#include "folder_lock.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <optional>
#include <regex>
#include <set>
#include <tuple>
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

train::FinetuneConfig finetune_config_from(const nlohmann::json& config) {
  train::FinetuneConfig f;
  f.head_epochs = get_or<int>(config, "train", "head_epochs", f.head_epochs);
  f.head_lr = get_or<double>(config, "train", "head_lr", f.head_lr);
  f.all_epochs = get_or<int>(config, "train", "all_epochs", f.all_epochs);
  f.all_lr = get_or<double>(config, "train", "all_lr", f.all_lr);
  f.batch_size = get_or<int>(config, "train", "batch_size", f.batch_size);
  f.momentum = get_or<double>(config, "train", "momentum", f.momentum);
  f.weight_decay = get_or<double>(config, "train", "weight_decay", f.weight_decay);
  f.seed = get_or<std::uint64_t>(config, "train", "seed", f.seed);
  f.augment = get_or<bool>(config, "train", "augment", f.augment);
  return f;
}

namespace {

nlohmann::json file_entry(const fs::path& folder, const std::string& name) {
  const fs::path file = folder / name;
  return {{"name", name}, {"bytes", fs::file_size(file)}, {"sha256", data::sha256_of_file(file)}};
}

// The role of the views a save added, "views-<generation>", named as its file is.
bool is_added_views_role(const std::string& role) {
  static const std::regex kAddedViews("views-[0-9]{1,10}");  // a generation fits an int32
  return std::regex_match(role, kAddedViews);
}

// Writes `folder`/`name`.h5, the sealed HDF5 file of a `kind` ("memory", "views", "encoder") that `fill` fills, and
// enters it in `files` as `role`.
template <typename Fill>
void write_role_file(const fs::path& folder, const std::string& kind, const std::string& name, const std::string& role,
                     nlohmann::json& files, Fill&& fill) {
  const std::string image = hdf5::translate_errors(folder / (name + ".h5"), "cannot write the bundle " + kind, [&] {
    hdf5::Writer out;
    out.attribute("/", "format", std::string(kBundleFormat) + "-" + kind);
    out.attribute("/", "version", std::int64_t{kBundleVersion});
    fill(out);
    return out.bytes();
  });
  write_file_atomically(folder / (name + ".h5"), image);
  files[role] = file_entry(folder, name + ".h5");
}

// The files of save generation `generation` (0 = as exported): memory and labels always, views and the encoder
// when given (`arch` names the encoder's), each with its manifest entry in `files`.
void write_state_files(const fs::path& folder, std::int64_t generation, const BundleUpdate& update,
                       const std::string& arch, nlohmann::json& files) {
  const std::string suffix = generation == 0 ? "" : "-" + std::to_string(generation);
  write_role_file(folder, "memory", "memory" + suffix, "memory", files, [&](hdf5::Writer& out) {
    hdf5::write_memory_state(out, "/memory", update.memory);
    out.text("/labels.json", nlohmann::json(update.labels).dump());
  });
  const std::string labels_name = "labels" + suffix + ".json";
  write_file_atomically(folder / labels_name, nlohmann::json({{"labels", update.labels}}).dump(2) + "\n");
  files["labels"] = file_entry(folder, labels_name);
  if (update.views != nullptr) {
    for (const std::string& role : views_roles({{"files", files}}))
      if (role != "views") files.erase(role);
    write_role_file(folder, "views", "views" + suffix, "views", files, [&](hdf5::Writer& out) {
      hdf5::write_views(out, "/views", update.views->views, update.views->next_id);
      hdf5::write_torch_generator(out, "/torch_generator", update.views->torch_generator);
    });
  }
  if (update.added_views != nullptr)
    write_role_file(folder, "views", "views" + suffix, "views" + suffix, files, [&](hdf5::Writer& out) {
      hdf5::write_views(out, "/views", update.added_views->views, update.added_views->next_id);
    });
  if (update.encoder != nullptr)
    write_role_file(folder, "encoder", "encoder" + suffix, "encoder", files, [&](hdf5::Writer& out) {
      hdf5::write_encoder_tensors(out, "/encoder", arch, *update.encoder);
    });
}

[[noreturn]] void bad_manifest(const fs::path& file, const std::string& key, const std::string& what) {
  throw std::runtime_error(file.string() + ": " + key + " " + what);
}

const nlohmann::json& field(const nlohmann::json& object, const fs::path& file, const std::string& key,
                            const std::string& path) {
  if (!object.is_object() || !object.contains(key)) bad_manifest(file, path, "is missing");
  return object.at(key);
}

std::int64_t integer_in(const nlohmann::json& object, const fs::path& file, const std::string& key,
                        const std::string& path, std::int64_t low, std::int64_t high) {
  const nlohmann::json& v = field(object, file, key, path);
  if (!v.is_number_integer() || (v.is_number_unsigned() && v.get<std::uint64_t>() > static_cast<std::uint64_t>(high)) ||
      v.get<std::int64_t>() < low || v.get<std::int64_t>() > high)
    bad_manifest(file, path, "must be an integer in [" + std::to_string(low) + ", " + std::to_string(high) + "], not " +
                                 v.dump());
  return v.get<std::int64_t>();
}

const std::string& text_of(const nlohmann::json& object, const fs::path& file, const std::string& key,
                           const std::string& path) {
  const nlohmann::json& v = field(object, file, key, path);
  if (!v.is_string()) bad_manifest(file, path, "must be a string, not " + v.dump());
  return v.get_ref<const std::string&>();
}

// A file entry names a file directly inside the bundle folder: no path, no "..", nothing hidden.
void check_file_entry(const nlohmann::json& entry, const fs::path& file, const std::string& path) {
  const std::string& name = text_of(entry, file, "name", path + ".name");
  if (name.empty() || name == "." || name == ".." || name.front() == '.' ||
      name.find_first_of("/\\") != std::string::npos || name.find('\0') != std::string::npos)
    bad_manifest(file, path + ".name", "must be a plain file name inside the bundle, not \"" + name + "\"");
  integer_in(entry, file, "bytes", path + ".bytes", 0, std::numeric_limits<std::int64_t>::max());
  const std::string& sha = text_of(entry, file, "sha256", path + ".sha256");
  if (sha.size() != 64 || sha.find_first_not_of("0123456789abcdef") != std::string::npos)
    bad_manifest(file, path + ".sha256", "must be 64 lowercase hex digits");
}

double number_in(const nlohmann::json& object, const fs::path& file, const std::string& key, const std::string& path,
                 double low, double high) {
  const nlohmann::json& v = field(object, file, key, path);
  if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < low || v.get<double>() > high)
    bad_manifest(file, path, "must be a number in [" + nlohmann::json(low).dump() + ", " + nlohmann::json(high).dump() +
                                 "], not " + v.dump());
  return v.get<double>();
}

// A bundle with views retrains with its "finetune" section: the run's train.* keys and the epochs run so far.
void check_finetune_section(const nlohmann::json& manifest, const fs::path& file, const std::string& kind) {
  if (!is_cnn(kind)) bad_manifest(file, "files.views", "is given for the static descriptor " + kind + " (nothing to retrain)");
  const nlohmann::json& f = field(manifest, file, "finetune", "finetune (a bundle with views retrains with it)");
  integer_in(f, file, "head_epochs", "finetune.head_epochs", 0, 100'000);
  integer_in(f, file, "all_epochs", "finetune.all_epochs", 0, 100'000);
  for (const char* rate : {"head_lr", "all_lr"})  // as train.head_lr and train.all_lr: in (0, 1e3]
    if (number_in(f, file, rate, std::string("finetune.") + rate, 0, 1e3) == 0)
      bad_manifest(file, std::string("finetune.") + rate, "must be > 0");
  integer_in(f, file, "batch_size", "finetune.batch_size", train::kMinBatchNormViews, 1'000'000);
  if (number_in(f, file, "momentum", "finetune.momentum", 0, 1) == 1)  // as train.momentum: in [0, 1)
    bad_manifest(file, "finetune.momentum", "must be < 1");
  number_in(f, file, "weight_decay", "finetune.weight_decay", 0, 1e3);
  integer_in(f, file, "seed", "finetune.seed", 0, std::numeric_limits<std::uint32_t>::max());
  if (!field(f, file, "augment", "finetune.augment").is_boolean()) bad_manifest(file, "finetune.augment", "must be true or false");
  integer_in(f, file, "epochs_run", "finetune.epochs_run", 0, std::numeric_limits<std::int64_t>::max());
}

// `bundle`/manifest.json if it is a bundle manifest, of a version in [oldest, kBundleVersion], whose file entries
// are sound (check_file_entry); throws std::runtime_error naming the file and the key otherwise.
nlohmann::json read_manifest_files(const fs::path& bundle, int oldest) {
  const fs::path file = bundle / "manifest.json";
  if (fs::exists(bundle) && !fs::is_directory(bundle))
    throw std::runtime_error(bundle.string() + ": is a file, not a bundle folder (the folder `ile export` wrote)");
  if (!fs::exists(file))
    throw std::runtime_error(file.string() + ": not found (is " + bundle.string() + " an ILE bundle?)");
  nlohmann::json manifest = read_json_file(file);
  if (!manifest.is_object() || !manifest.contains("format") || manifest["format"] != kBundleFormat)
    throw std::runtime_error(file.string() + ": not an ILE bundle manifest");
  const nlohmann::json version = manifest.value("version", nlohmann::json());
  if (!version.is_number_integer() || version.get<std::int64_t>() < oldest || version.get<std::int64_t>() > kBundleVersion)
    throw std::runtime_error(file.string() + ": bundle format version " + version.dump() + "; this ile reads version " +
                             std::to_string(kBundleVersion) +
                             (version.is_number_integer() && version.get<std::int64_t>() > kBundleVersion
                                  ? " (a newer ile wrote it: use that ile, or export it again with this one)"
                                  : " (export it again with this ile)"));
  const nlohmann::json& files = field(manifest, file, "files", "files");
  if (!files.is_object()) bad_manifest(file, "files", "must be an object");
  for (const auto& [role, entry] : files.items()) {
    check_file_entry(entry, file, "files." + role);
    if (is_added_views_role(role) && !files.contains("views")) bad_manifest(file, "files." + role, "is given without files.views");
  }
  return manifest;
}

// The first version whose manifest records every file's size and SHA-256: a bundle since then may be replaced.
constexpr int kFirstHashedBundleVersion = 2;

}  // namespace

nlohmann::json read_bundle_manifest(const fs::path& bundle) {
  const fs::path file = bundle / "manifest.json";
  nlohmann::json manifest = read_manifest_files(bundle, kBundleVersion);
  integer_in(manifest, file, "generation", "generation", 0, std::numeric_limits<std::int32_t>::max());
  if (manifest.contains("model_version"))  // bundles exported before it are version 0
    integer_in(manifest, file, "model_version", "model_version", 0, std::numeric_limits<std::uint32_t>::max());

  const nlohmann::json& files = manifest.at("files");
  for (const char* role : {"memory", "labels"}) field(files, file, role, std::string("files.") + role);

  const nlohmann::json& m = field(manifest, file, "memory", "memory");
  try {
    memory::parse_metric(text_of(m, file, "metric", "memory.metric"));
    memory::parse_policy(text_of(m, file, "policy", "memory.policy"));
  } catch (const std::invalid_argument& e) {
    bad_manifest(file, "memory", e.what());
  }
  integer_in(m, file, "k", "memory.k", 1, 1'000'000);
  integer_in(m, file, "cap", "memory.cap", 0, std::numeric_limits<std::int64_t>::max());
  integer_in(m, file, "n_updates", "memory.n_updates", 1, std::numeric_limits<std::int32_t>::max());
  const nlohmann::json& unknown = field(m, file, "unknown_distance", "memory.unknown_distance");
  if (!unknown.is_number() || !std::isfinite(unknown.get<double>()) || unknown.get<double>() < 0)
    bad_manifest(file, "memory.unknown_distance", "must be a finite number >= 0, not " + unknown.dump());
  const nlohmann::json& seed = field(m, file, "seed", "memory.seed");
  if (!seed.is_number_unsigned() && !(seed.is_number_integer() && seed.get<std::int64_t>() >= 0))
    bad_manifest(file, "memory.seed", "must be a non-negative integer, not " + seed.dump());

  const nlohmann::json& d = field(manifest, file, "descriptor", "descriptor");
  const std::string& kind = text_of(d, file, "kind", "descriptor.kind");
  const auto& kinds = descriptors::descriptor_kinds();
  if (std::find(kinds.begin(), kinds.end(), kind) == kinds.end())
    bad_manifest(file, "descriptor.kind", "\"" + kind + "\" is not a descriptor kind");
  integer_in(d, file, "size", "descriptor.size", 0, 4096);
  if (is_cnn(kind)) {
    const nlohmann::json& e = field(d, file, "encoder", "descriptor.encoder");
    if (text_of(e, file, "arch", "descriptor.encoder.arch") != kind)
      bad_manifest(file, "descriptor.encoder.arch", "is " + e.at("arch").dump() + ", but descriptor.kind is " + kind);
    // ile preprocesses with ImageNet's statistics: a manifest that records others describes another encoder.
    for (const auto& [key, expected] : {std::pair{"mean_rgb", encoders::kImageNetMean}, {"std_rgb", encoders::kImageNetStd}}) {
      const std::string path = std::string("descriptor.encoder.") + key;
      const nlohmann::json& values = field(e, file, key, path);
      bool same = values.is_array() && values.size() == expected.size();
      for (std::size_t c = 0; same && c < expected.size(); ++c)
        same = values[c].is_number() && std::abs(values[c].get<double>() - expected[c]) < 1e-6;
      if (!same)
        bad_manifest(file, path, "is " + values.dump() + ", but the encoder expects " + nlohmann::json(expected).dump());
    }
    integer_in(e, file, "input_size", "descriptor.encoder.input_size", 16, 1024);
    for (const char* flag : {"channels_last", "normalize", "gap512", "optimize_inference"})
      if (!field(e, file, flag, std::string("descriptor.encoder.") + flag).is_boolean())
        bad_manifest(file, std::string("descriptor.encoder.") + flag, "must be true or false");
    field(files, file, "encoder", "files.encoder (a " + kind + " bundle needs its encoder)");
  } else if (d.contains("encoder") || files.contains("encoder")) {
    bad_manifest(file, "descriptor.encoder", "is given for the static descriptor " + kind);
  }
  if (files.contains("views")) check_finetune_section(manifest, file, kind);
  return manifest;
}

fs::path verified_bundle_file(const fs::path& bundle, const nlohmann::json& manifest, const std::string& role) {
  const nlohmann::json& entry = manifest.at("files").at(role);
  const fs::path file = bundle / entry.at("name").get<std::string>();
  if (!fs::is_regular_file(file)) throw std::runtime_error(file.string() + ": missing from the bundle");
  const std::uintmax_t bytes = fs::file_size(file);
  if (bytes != entry.at("bytes").get<std::uintmax_t>())
    throw std::runtime_error(file.string() + ": " + std::to_string(bytes) + " bytes, but the manifest records " +
                             entry.at("bytes").dump() + ": the bundle is damaged (export it again)");
  if (data::sha256_of_file(file) != entry.at("sha256").get<std::string>())
    throw std::runtime_error(file.string() + ": its SHA-256 differs from the manifest's: the bundle is damaged "
                             "(export it again)");
  return file;
}

std::vector<std::string> views_roles(const nlohmann::json& manifest) {
  std::vector<std::pair<std::int64_t, std::string>> added;
  const nlohmann::json& files = manifest.at("files");
  for (const auto& [role, entry] : files.items())
    if (is_added_views_role(role)) added.emplace_back(std::stoll(role.substr(6)), role);
  std::sort(added.begin(), added.end());
  std::vector<std::string> roles;
  if (files.contains("views")) roles.push_back("views");
  for (const auto& generation_role : added) roles.push_back(generation_role.second);
  return roles;
}

BundleViews read_bundle_views(const std::vector<fs::path>& files) {
  BundleViews views;
  std::set<std::uint64_t> ids;
  for (std::size_t i = 0; i < files.size(); ++i) {
    const fs::path& file = files[i];
    const hdf5::Reader in(file);
    if (!in.has_attribute("/", "format") || in.string_attribute("/", "format") != std::string(kBundleFormat) + "-views")
      throw std::runtime_error(file.string() + ": not an ILE bundle views file");
    if (in.int_attribute("/", "version") != kBundleVersion)
      throw std::runtime_error(file.string() + ": bundle views of another format version");
    auto [next_id, read] = hdf5::read_views(in, "/views");
    for (auto& view : read) {
      if (!ids.insert(view.first).second)
        throw std::runtime_error(file.string() + ": view " + std::to_string(view.first) + " is in an earlier views file too");
      views.views.push_back(std::move(view));
    }
    views.next_id = std::max(views.next_id, next_id);
    if (i == 0) views.torch_generator = hdf5::read_torch_generator(in, "/torch_generator");
  }
  return views;
}

namespace {

// The generation in the name of a generation's file (memory-N.h5, views-N.h5, encoder-N.h5, labels-N.json), as
// written, or nothing for another name.
std::optional<std::string> generation_in_name(const std::string& name) {
  static const std::regex kGenerationFile(R"((?:memory|views|encoder)-([0-9]+)\.h5|labels-([0-9]+)\.json)");
  std::smatch match;
  if (!std::regex_match(name, match, kGenerationFile)) return std::nullopt;
  return match[1].matched ? match[1].str() : match[2].str();
}

// What an interrupted teach, save or write leaves in a bundle folder, other than the names `in_use`: files of
// another generation, temporaries of atomic writes.
std::vector<std::string> leftovers(const fs::path& folder, const std::vector<std::string>& in_use) {
  static const std::regex kTemporary(
      R"((manifest\.json|(memory|views|encoder)(-[0-9]+)?\.h5|labels(-[0-9]+)?\.json|vocabulary\.yml)\.tmp\.[0-9]+)");
  std::vector<std::string> found;
  for (const fs::directory_entry& entry : fs::directory_iterator(folder)) {
    const std::string name = entry.path().filename().string();
    if (entry.is_regular_file() && (generation_in_name(name) || std::regex_match(name, kTemporary)) &&
        std::find(in_use.begin(), in_use.end(), name) == in_use.end())
      found.push_back(name);
  }
  return found;
}

// The next save's generation: above the manifest's and above that of every generation's file in `folder`, so that a
// save never writes over a file that the manifest on disk may name (a save whose commit, the rename of
// manifest.json, succeeded but which failed after it, syncing the folder, leaves `manifest` a generation behind).
// A file of a generation beyond read_bundle_manifest's bound is named by no manifest, and is passed over.
std::int64_t next_generation(const fs::path& folder, const nlohmann::json& manifest) {
  constexpr std::int64_t kLastGeneration = std::numeric_limits<std::int32_t>::max();
  std::int64_t last = manifest.value("generation", std::int64_t{0});
  for (const fs::directory_entry& entry : fs::directory_iterator(folder)) {
    const std::optional<std::string> digits = generation_in_name(entry.path().filename().string());
    if (entry.is_regular_file() && digits && digits->size() <= 10 && std::stoll(*digits) < kLastGeneration)
      last = std::max<std::int64_t>(last, std::stoll(*digits));
  }
  return last + 1;
}

}  // namespace

void write_bundle_update(const fs::path& bundle, nlohmann::json& manifest, const BundleUpdate& update) {
  // Saves of several processes take turns, and one whose bundle another process saved (or exported) since it
  // read it is refused: its memory lacks what that process wrote, which its commit would remove.
  const FolderLock lock(bundle);
  const nlohmann::json on_disk = read_json_file(bundle / "manifest.json");
  const std::int64_t disk_generation = on_disk.value("generation", std::int64_t{0});
  const std::int64_t read_generation = manifest.value("generation", std::int64_t{0});
  if (!lock.still_in_place() || disk_generation != read_generation ||
      on_disk.value("files", nlohmann::json()) != manifest["files"])
    throw std::runtime_error(bundle.string() + ": changed by another process since this one read it (generation " +
                             std::to_string(disk_generation) + " on disk, " + std::to_string(read_generation) +
                             " here): not saved, so as not to discard what that process wrote; open it again");
  // On a copy: a write that fails leaves `manifest` naming the files on disk, so that the next save starts over.
  nlohmann::json next = manifest;
  const std::int64_t generation = next_generation(bundle, manifest);
  const std::string arch = update.encoder != nullptr ? next["descriptor"]["encoder"]["arch"].get<std::string>() : "";
  write_state_files(bundle, generation, update, arch, next["files"]);
  next["generation"] = generation;
  try {
    write_file_atomically(bundle / "manifest.json", next.dump(2) + "\n");
  } catch (const std::exception&) {
    // Failed after its rename (syncing the folder): the bundle is the new one, which the next save starts from.
    try {
      if (read_json_file(bundle / "manifest.json") == next) manifest = next;
    } catch (const std::exception&) {  // missing or unreadable: the next save's check refuses it
    }
    throw;
  }
  // The files replaced, and what an interrupted save left (an encoder-N.h5 is as large as the network): a
  // removal that fails is harmless, since the manifest names the files in use.
  std::vector<std::string> in_use{"manifest.json"};
  for (const auto& entry : next["files"]) in_use.push_back(entry["name"].get<std::string>());
  std::error_code ignored;
  for (const auto& entry : manifest["files"])
    if (std::find(in_use.begin(), in_use.end(), entry["name"].get<std::string>()) == in_use.end())
      fs::remove(bundle / entry["name"].get<std::string>(), ignored);
  for (const std::string& name : leftovers(bundle, in_use)) fs::remove(bundle / name, ignored);
  manifest = std::move(next);
}

std::vector<std::string> bundle_entries(const fs::path& folder) {
  // Of an older version too: a newer ile's export replaces it.
  const nlohmann::json manifest = read_manifest_files(folder, kFirstHashedBundleVersion);
  std::vector<std::string> entries{"manifest.json"};
  for (const auto& [role, entry] : manifest.at("files").items()) {
    verified_bundle_file(folder, manifest, role);
    entries.push_back(entry.at("name").get<std::string>());
  }
  for (const std::string& name : leftovers(folder, entries)) entries.push_back(name);
  return entries;
}

bool is_bundle(const fs::path& folder) {
  try {
    bundle_entries(folder);
    return true;
  } catch (const std::exception&) {  // no manifest, an invalid one, or files that do not match it
    return false;
  }
}

nlohmann::json export_bundle(const Checkpoint& checkpoint, const fs::path& out, bool force, bool with_views) {
  const descriptors::DescriptorConfig descriptor = descriptor_config_from(checkpoint.config);
  const memory::MemoryConfig memory = memory_config_from(checkpoint.config, checkpoint.variant);
  if (is_cnn(descriptor.kind) != !checkpoint.encoder_arch.empty())
    throw std::runtime_error("checkpoint: its config says descriptor " + descriptor.kind + " but its encoder disagrees");
  if (with_views && !is_cnn(descriptor.kind))
    throw std::invalid_argument("the views serve retraining an encoder, and descriptor " +
                                descriptor.kind + " has none");

  StagedOutput staged(out, {"a bundle folder", true, is_bundle, bundle_entries}, force);
  const fs::path& building = staged.path();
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
      {"generation", 0},
      {"model_version", 0},
      {"files", nlohmann::json::object()}};
  if (!descriptor.vocabulary.empty()) {
    fs::copy_file(descriptor.vocabulary, building / "vocabulary.yml");
    manifest["files"]["vocabulary"] = file_entry(building, "vocabulary.yml");
  }
  BundleUpdate files{checkpoint.memory, checkpoint.label_names};
  if (is_cnn(descriptor.kind)) {
    manifest["descriptor"]["encoder"] = {
        {"arch", checkpoint.encoder_arch},
        {"input_size", descriptor.encoder.input_size},
        {"normalize", descriptor.encoder.normalize},
        {"gap512", descriptor.encoder.gap512},
        {"channels_last", descriptor.encoder.channels_last},
        {"optimize_inference", descriptor.encoder.optimize_inference},
        {"mean_rgb", encoders::kImageNetMean},
        {"std_rgb", encoders::kImageNetStd},
        {"input", "N x 3 x input_size x input_size float, RGB scaled to [0, 1], minus mean_rgb, over std_rgb"}};
    files.encoder = &checkpoint.encoder_tensors;
  }
  BundleViews views;
  if (with_views) {
    // The views of the memory's clusters: what the learner's next finetune would train on.
    std::set<std::uint64_t> kept;
    for (const memory::Cluster& cluster : checkpoint.memory.clusters) kept.insert(cluster.view_id);
    for (const auto& view : checkpoint.views)
      if (kept.count(view.first) > 0) views.views.push_back(view);
    views.next_id = checkpoint.next_view_id;
    views.torch_generator = checkpoint.torch_generator;
    files.views = &views;
    const train::FinetuneConfig f = finetune_config_from(checkpoint.config);
    manifest["finetune"] = {{"head_epochs", f.head_epochs}, {"head_lr", f.head_lr},
                            {"all_epochs", f.all_epochs},   {"all_lr", f.all_lr},
                            {"batch_size", f.batch_size},   {"momentum", f.momentum},
                            {"weight_decay", f.weight_decay}, {"seed", f.seed},
                            {"augment", f.augment},         {"epochs_run", checkpoint.finetune_epochs_run}};
  }
  write_state_files(building, 0, files, checkpoint.encoder_arch, manifest["files"]);
  write_file_atomically(building / "manifest.json", manifest.dump(2) + "\n");
  staged.commit();
  return manifest;
}

}  // namespace ile::io
