#pragma once
#include "ile/descriptors/factory.h"
#include "ile/io/checkpoint.h"
#include "ile/memory/cluster_memory.h"

#include <nlohmann/json.hpp>

#include <filesystem>
#include <functional>
#include <string>

// The export bundle a robot pipeline loads (format in checkpoints/README.md): manifest.json, memory.h5
// (the memory and the label names, in one file so that teaching saves atomically), labels.json (the names,
// for people) and, for CNN descriptors, encoder.pt (TorchScript, eval mode, frozen).
namespace ile::io {

inline constexpr const char* kBundleFormat = "ile-bundle";
inline constexpr int kBundleVersion = 1;

// The descriptor and memory a run's effective config describes (what `ile run` built).
descriptors::DescriptorConfig descriptor_config_from(const nlohmann::json& config);
memory::MemoryConfig memory_config_from(const nlohmann::json& config, const std::string& variant);

// Writes the memory state and label names of a bundle atomically.
void write_bundle_memory(const std::filesystem::path& file, const memory::MemoryState& memory,
                         const std::vector<std::string>& label_names);

// Turns a file of encoder tensors (torch::pickle_save of {"arch", "gap512", "normalize", "tensors"}) into a
// TorchScript embedder at the second path; `ile export` runs scripts/export_torchscript.py for it.
using TorchScriptMaker = std::function<void(const std::filesystem::path&, const std::filesystem::path&)>;

// Writes the bundle of `checkpoint` into `out` (a new folder; an existing bundle there is replaced only once
// the new one is complete). Returns the manifest.
nlohmann::json export_bundle(const Checkpoint& checkpoint, const std::filesystem::path& out,
                             const TorchScriptMaker& make_torchscript);

}  // namespace ile::io
