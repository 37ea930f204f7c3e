#pragma once
#include "ile/encoders/encoder.h"

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace ile::encoders {

// ILE weight files are written by scripts/convert_torchvision.py: a torch.save zip archive holding the dict
// {"format": "ile-weights", "version": 1, "arch": ARCH, "tensors": {torchvision name: tensor}}, readable with
// torch::pickle_load (which cannot read an OrderedDict state_dict directly).
inline constexpr const char* kWeightsFormat = "ile-weights";
inline constexpr int64_t kWeightsVersion = 2;  // 2: the SHA-256 of the tensors

struct TensorInfo {
  std::string name;
  std::vector<int64_t> shape;
  std::string dtype;
};

struct WeightsFile {
  std::string arch;           // as recorded by the converter
  std::string detected_arch;  // the architecture whose names and shapes match, or "" if none
  int64_t num_classes = 0;    // rows of the head
  std::string sha256;         // of the tensors, as recorded and verified
  std::vector<TensorInfo> tensors;  // in file order
};

// Reads and validates a weight file without loading it into a module; a truncated, foreign or damaged (SHA-256
// of the tensors not as recorded) file throws std::runtime_error naming the file.
WeightsFile inspect_weights(const std::filesystem::path& file);

// Copies every tensor into `encoder`'s parameters and buffers. Every name and shape must match (the head too:
// resize it first with set_num_classes); the first mismatch throws std::runtime_error naming the file and the
// tensor.
void load_weights(EncoderImpl& encoder, const std::filesystem::path& file);

// Builds the recorded architecture with the file's head size and loads it.
Encoder load_encoder(const std::filesystem::path& file, const EncoderOptions& options = {});

}  // namespace ile::encoders
