#pragma once
#include "ile/data/progress.h"

#include <opencv2/core/mat.hpp>

#include <cstddef>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

namespace ile::data {

// Writes every image file under `root` (recursively; .png, .jpg, .jpeg, .bmp; sorted by relative path) into
// the HDF5 file `out`, decoded exactly as load_image() decodes it (uint8, 1 or 3 channels), once. The file is
// written to a temporary name and renamed, so a failed pack leaves no partial `out`. Returns the image count.
std::size_t write_image_pack(const std::filesystem::path& root, const std::filesystem::path& out,
                             const Progress& progress = {});

// Read access to a pack: images by their path relative to the packed root ("s1/o1/C_01_01_000.png").
// Opening checks the format tag and version; a missing, truncated or foreign file throws InputError naming it.
class ImagePack {
 public:
  explicit ImagePack(const std::filesystem::path& file);
  ~ImagePack();
  ImagePack(const ImagePack&) = delete;
  ImagePack& operator=(const ImagePack&) = delete;

  const std::filesystem::path& file() const { return file_; }
  std::size_t size() const { return paths_.size(); }
  const std::vector<std::string>& paths() const { return paths_; }
  bool contains(const std::string& relative_path) const { return index_.count(relative_path) > 0; }
  // The image stored for `relative_path`; throws InputError naming the pack if it holds no such path.
  cv::Mat read(const std::string& relative_path) const;
  cv::Mat read(std::size_t index) const;

 private:
  struct Storage;  // the open HDF5 objects, kept out of this header
  std::filesystem::path file_;
  std::vector<std::string> paths_;
  std::unordered_map<std::string, std::size_t> index_;
  std::unique_ptr<Storage> storage_;
};

}  // namespace ile::data
