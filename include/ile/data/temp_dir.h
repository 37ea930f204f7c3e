#pragma once
#include <filesystem>
#include <random>
#include <string>

// The one helper for scratch folders, of the benchmarks and the tests alike (data is the lowest stage).
namespace ile {

// A fresh folder under the system temp dir (`<prefix>-<random>`), removed with everything in it.
class TempDir {
 public:
  explicit TempDir(const std::string& prefix = "ile") {
    std::random_device random;
    do {
      path_ = std::filesystem::temp_directory_path() / (prefix + "-" + std::to_string(random()));
    } while (!std::filesystem::create_directory(path_));
  }
  ~TempDir() {
    std::error_code ignored;
    std::filesystem::remove_all(path_, ignored);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

}  // namespace ile
