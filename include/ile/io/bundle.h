#pragma once
#include "ile/descriptors/factory.h"
#include "ile/io/checkpoint.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/finetuner.h"

#include <nlohmann/json.hpp>

#include <filesystem>
#include <string>
#include <vector>

// The export bundle a robot pipeline loads (format in checkpoints/README.md): manifest.json, memory.h5
// (the memory and the label names, in one file so that teaching saves atomically), labels.json (the names,
// for people) and, for CNN descriptors, encoder.h5 (the network's tensors by name; ile::Recognizer rebuilds
// the C++ encoder of the manifest's arch around them, so neither export nor deployment needs Python) and, when
// exported with views, views.h5 (the views the memory's clusters came from, for Recognizer::retrain).
namespace ile::io {

inline constexpr const char* kBundleFormat = "ile-bundle";
// 2: every file's size and SHA-256 in the manifest; the memory and labels files renamed at each teach.
// 3: encoder.h5 (tensors) instead of a TorchScript encoder.pt. 4: its HDF5 files sealed (ile/data/hdf5.h).
// 5: views files (views.h5, and views-<generation>.h5 of the views later saves added) and the manifest's finetune
// section (retraining) and model_version: an older ile, which would drop the views at its first save, refuses it.
inline constexpr int kBundleVersion = 5;

// The descriptor and memory a run's effective config describes (what `ile run` built).
descriptors::DescriptorConfig descriptor_config_from(const nlohmann::json& config);
memory::MemoryConfig memory_config_from(const nlohmann::json& config, const std::string& variant);
// The two-phase finetune of a run's effective config (train.*) or of a bundle manifest's "finetune" section.
train::FinetuneConfig finetune_config_from(const nlohmann::json& config);

// Reads `bundle`/manifest.json and checks every field a reader uses (format, version, types and ranges, that
// file entries are plain names inside the folder); throws std::runtime_error naming the file and the key.
nlohmann::json read_bundle_manifest(const std::filesystem::path& bundle);
// The bundle's file of `role` ("memory", "labels", "encoder", "vocabulary", views_roles), after checking that its size and
// SHA-256 are those the manifest records; throws naming the file otherwise.
std::filesystem::path verified_bundle_file(const std::filesystem::path& bundle, const nlohmann::json& manifest,
                                           const std::string& role);

// What a bundle exported with views keeps for retraining (views.h5): the views the memory's clusters came from
// (by view id), the view id counter, and LibTorch's generator as the run left it, so that a retrain continues the
// run as its learner would. The finetune's settings and epochs run are the manifest's "finetune" section.
struct BundleViews {
  std::vector<std::pair<std::uint64_t, learner::ViewStore::View>> views;
  std::uint64_t next_id = 0;
  at::Tensor torch_generator;
};
// The roles of a bundle's views files in the order they were written: "views" (as exported, or as a save last
// wrote them all), then "views-<generation>" for the views each later save added (so that a teach's save writes
// its new views, not all of them). Empty without views.
std::vector<std::string> views_roles(const nlohmann::json& manifest);
// Reads a bundle's views files (verified_bundle_file of views_roles, in that order): their views together, the
// highest of their view id counters and the generator of the first. Views that no cluster refers to any more may be among
// them. Throws std::runtime_error naming the file.
BundleViews read_bundle_views(const std::vector<std::filesystem::path>& files);

// What ile::Recognizer writes back into its bundle.
struct BundleUpdate {
  const memory::MemoryState& memory;
  const std::vector<std::string>& labels;
  // A bundle with views: all its views, which replace its views files, or only those added since they were
  // written (their generator is not written), a views file beside them.
  const BundleViews* views = nullptr;
  const BundleViews* added_views = nullptr;
  // A retrained encoder's tensors (by name); null keeps the bundle's encoder.
  const std::vector<std::pair<std::string, at::Tensor>>* encoder = nullptr;
};
// Writes the update's files under new names (of a generation no file in the folder has), then `manifest` (its
// other keys as given: model_version and finetune.epochs_run go with a retrained encoder) naming them and their
// hashes (atomically: that rename is the commit), then removes the files they replace and what interrupted saves
// left (bundle_entries's leftovers).
// `manifest` is updated to what was written (also when the write fails after its commit). Saves of several
// processes take turns (a lock on the folder), and one is refused with std::runtime_error when the bundle on disk
// is no longer the one `manifest` describes (another process saved or exported it since).
void write_bundle_update(const std::filesystem::path& bundle, nlohmann::json& manifest, const BundleUpdate& update);

// The names in `folder` that its bundle consists of: manifest.json and the files it lists, after checking the
// manifest's file entries (of this or an older version since 2, which records them all) and every file's size
// and SHA-256; throws std::runtime_error otherwise.
std::vector<std::string> bundle_entries(const std::filesystem::path& folder);
// Whether bundle_entries succeeds: a valid bundle that `ile export` may replace.
bool is_bundle(const std::filesystem::path& folder);

// Writes the bundle of `checkpoint` into `out`: a new folder, or one holding a valid bundle and nothing else,
// which is replaced only once the new one is complete (removing just the old bundle's files). Anything else at
// `out` is refused unless `force`. `with_views` adds views.h5 and the manifest's "finetune" section (a CNN
// descriptor only: std::invalid_argument otherwise). Returns the manifest.
nlohmann::json export_bundle(const Checkpoint& checkpoint, const std::filesystem::path& out, bool force = false,
                             bool with_views = false);

}  // namespace ile::io
