#pragma once
#include "ile/eval/evaluator.h"
#include "ile/learner/learner.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/finetuner.h"

#include <ATen/core/Tensor.h>
#include <nlohmann/json.hpp>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace ile::descriptors {
class EncoderDescriptor;
}

// Checkpoints of a run, written after every checkpoint.every batches: everything needed to continue as if
// never interrupted. One HDF5 file each (format in checkpoints/README.md), written atomically.
namespace ile::io {

inline constexpr const char* kCheckpointFormat = "ile-checkpoint";
// 2: attributes checksummed (ile/data/hdf5.h). 3: the run record holds the continual-learning scores.
// 4: sealed (ile/data/hdf5.h): the SHA-256 of the file in its first 512 bytes, verified before HDF5 parses it.
inline constexpr int kCheckpointVersion = 4;

struct Checkpoint {
  nlohmann::json config;   // the run's effective config
  std::string variant;
  std::vector<std::string> label_names;  // of the stream, by label id
  eval::RunRecord record;  // the steps so far; record.steps.size() batches are learned (the stream cursor)
  memory::MemoryState memory;
  std::uint64_t next_view_id = 0;
  std::vector<std::pair<std::uint64_t, learner::ViewStore::View>> views;
  std::string encoder_arch;  // empty for a static descriptor
  std::vector<std::pair<std::string, at::Tensor>> encoder_tensors;  // parameters and buffers by name
  std::uint64_t finetune_epochs_run = 0;
  at::Tensor torch_generator;  // LibTorch's default CPU generator (head init of new labels, dropout)
};

// The state of `learner` (and of `finetuner`, if any) after `record.steps.size()` batches.
Checkpoint capture_checkpoint(learner::Learner& learner, const train::TwoPhaseFinetuner* finetuner,
                              const nlohmann::json& config, const std::string& variant,
                              const std::vector<std::string>& label_names, const eval::RunRecord& record);
// Every field of a run record but the label names and experiences (the stream's), as a checkpoint keeps it, and
// back; the latter throws nlohmann::json::exception on a document of another shape.
nlohmann::json run_record_json(const eval::RunRecord& record);
eval::RunRecord run_record_from_json(const nlohmann::json& json);

// Copies `tensors` (by name, as Checkpoint::encoder_tensors) into `encoder`, sizing its head first; throws
// std::invalid_argument when one is missing, unknown or of another shape.
void restore_encoder(descriptors::EncoderDescriptor& encoder,
                     const std::vector<std::pair<std::string, at::Tensor>>& tensors);
// Puts `checkpoint` back into a learner built from the same config; throws std::invalid_argument on a mismatch.
void restore_checkpoint(const Checkpoint& checkpoint, learner::Learner& learner, train::TwoPhaseFinetuner* finetuner);

// Writes atomically (temporary file, fsync, rename, fsync of the folder).
void write_checkpoint(const std::filesystem::path& file, const Checkpoint& checkpoint);
// Throws std::runtime_error naming `file` when it is missing, truncated, corrupt (checksums), foreign or of
// another format version.
Checkpoint read_checkpoint(const std::filesystem::path& file);

// The checkpoints/ folder of a run: step-NNNNNN.h5 files, the newest `keep` kept.
class CheckpointFolder {
 public:
  CheckpointFolder(std::filesystem::path dir, std::size_t keep);
  const std::filesystem::path& dir() const { return dir_; }
  // Writes the checkpoint after `record.steps.size()` batches, then removes all but the newest `keep`.
  std::filesystem::path save(const Checkpoint& checkpoint);
  // The newest checkpoint that reads back; unreadable ones are reported through `skipped(file, reason)` and
  // passed over. Leftover temporary files of an interrupted write are removed. nullopt if none is valid.
  std::optional<std::pair<std::filesystem::path, Checkpoint>> newest_valid(
      const std::function<void(const std::filesystem::path&, const std::string&)>& skipped) const;
  // The checkpoint files, oldest first.
  std::vector<std::filesystem::path> all() const;

 private:
  std::filesystem::path dir_;
  std::size_t keep_;
};

}  // namespace ile::io
