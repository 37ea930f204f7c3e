#pragma once
#include "ile/data/stream.h"

#include <cstdint>
#include <filesystem>
#include <optional>

namespace ile::data {

inline constexpr const char* kFashionMnistDir = "/usr/share/datasets/fashion-mnist";

struct FashionMnistConfig {
  std::filesystem::path dir = kFashionMnistDir;
  int classes_per_batch = 2;
  std::size_t train_per_class = 0;  // 0 = all
  std::size_t test_per_class = 0;   // 0 = all
  std::uint64_t seed = 0;
};

// Raw IDX content: images as one uint8 28x28 Mat each, labels 0-9.
struct IdxImages {
  std::vector<cv::Mat> images;
  std::vector<int> labels;
};

// Reads an images/labels pair of IDX files, gzip-compressed or not, validating magic numbers and sizes.
IdxImages read_idx_pair(const std::filesystem::path& images_file, const std::filesystem::path& labels_file);

// Protocol class_incremental: classes in label order, `classes_per_batch` new classes per training batch,
// samples shuffled inside a batch by `seed`; the test set holds every class.
Stream fashion_mnist_stream(const FashionMnistConfig& config);

const std::vector<std::string>& fashion_mnist_class_names();

}  // namespace ile::data
