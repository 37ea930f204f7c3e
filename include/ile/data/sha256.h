#pragma once
#include <filesystem>
#include <string>
#include <string_view>

// SHA-256 (OpenSSL's) as 64 lowercase hex digits: the integrity checks of bundles and weight files.
namespace ile::data {

class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  void add(std::string_view bytes);
  std::string hex();  // ends the digest

 private:
  struct Context;
  Context* context_;
};

std::string sha256_hex(std::string_view bytes);
// Of a file's contents, read in chunks; throws InputError naming the file when it cannot be read.
std::string sha256_of_file(const std::filesystem::path& file);

}  // namespace ile::data
