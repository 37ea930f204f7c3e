#include "ile/data/hdf5.h"

#include "ile/data/error.h"
#include "ile/data/sha256.h"

#include <array>
#include <fstream>
#include <sstream>
#include <system_error>

namespace ile::data::hdf5 {
namespace {

namespace fs = std::filesystem;

std::recursive_mutex& library_mutex() {
  static std::recursive_mutex mutex;
  return mutex;
}

std::string& last_error() {
  static std::string message;
  return message;
}

herr_t keep_innermost(unsigned depth, const H5E_error2_t* error, void*) {
  if (depth == 0 && error->desc != nullptr) last_error() = error->desc;  // walking upward: 0 = innermost
  return 0;
}

herr_t record_error_stack(hid_t stack, void*) {
  H5Ewalk2(stack, H5E_WALK_UPWARD, keep_innermost, nullptr);
  return 0;
}

// The user block, as text so that `head -c 512 FILE` shows it:
//   ile-sealed-hdf5 1\nsha256 <64 hex digits>\nbytes <length of the rest>\n, then zero bytes.
const std::string kSealTag = "ile-sealed-hdf5 1\n";

std::string seal_text(const std::string& sha256, std::uintmax_t bytes) {
  std::string text = kSealTag + "sha256 " + sha256 + "\nbytes " + std::to_string(bytes) + "\n";
  text.resize(kSealBytes, '\0');
  return text;
}

// The SHA-256 and length of everything after the user block.
std::pair<std::string, std::uintmax_t> digest_after_seal(std::istream& in) {
  in.seekg(static_cast<std::streamoff>(kSealBytes));
  Sha256 sha;
  std::uintmax_t bytes = 0;
  std::array<char, 1 << 16> chunk{};
  while (in) {
    in.read(chunk.data(), chunk.size());
    const auto read = static_cast<std::size_t>(in.gcount());
    sha.add(std::string_view(chunk.data(), read));
    bytes += read;
  }
  return {sha.hex(), bytes};
}

}  // namespace

Session::Session() : lock_(library_mutex()) {
  H5Eget_auto2(H5E_DEFAULT, &saved_handler_, &saved_data_);
  H5Eset_auto2(H5E_DEFAULT, record_error_stack, nullptr);
  last_error().clear();
}

Session::~Session() { H5Eset_auto2(H5E_DEFAULT, saved_handler_, saved_data_); }

std::string reason(const H5::Exception& error) {
  return last_error().empty() ? error.getDetailMsg() : last_error();
}

H5::FileCreatPropList sealed_creation() {
  H5::FileCreatPropList creation;
  creation.setUserblock(kSealBytes);
  return creation;
}

void seal_image(std::string& image) { image.insert(0, seal_text(sha256_hex(image), image.size())); }

void seal_file(const fs::path& file) {
  std::fstream stream(file, std::ios::in | std::ios::out | std::ios::binary);
  if (!stream) throw InputError(file, 0, "cannot be opened to seal it");
  const auto [sha256, bytes] = digest_after_seal(stream);
  stream.clear();
  stream.seekp(0);
  const std::string seal = seal_text(sha256, bytes);
  stream.write(seal.data(), static_cast<std::streamsize>(seal.size()));
  stream.flush();
  if (!stream) throw InputError(file, 0, "cannot write its seal");
}

void verify_seal(const fs::path& file) {
  std::error_code error;
  if (!fs::is_regular_file(file, error)) throw InputError(file, 0, "file not found");
  std::ifstream in(file, std::ios::binary);
  if (!in) throw InputError(file, 0, "cannot be read");
  std::string seal(kSealBytes, '\0');
  in.read(seal.data(), static_cast<std::streamsize>(seal.size()));
  if (in.gcount() != static_cast<std::streamsize>(kSealBytes) || seal.compare(0, kSealTag.size(), kSealTag) != 0) {
    throw InputError(file, 0,
                     "not a sealed ILE file (its first bytes are not \"ile-sealed-hdf5 1\"): damaged, not written "
                     "by ILE, or written by an ILE older than checkpoint version 4, bundle version 4 and image "
                     "pack version 3; write it again");
  }
  std::istringstream fields(seal.substr(kSealTag.size()));
  std::string sha_key, sha256, bytes_key;
  std::uintmax_t bytes = 0;
  if (!(fields >> sha_key >> sha256 >> bytes_key >> bytes) || sha_key != "sha256" || bytes_key != "bytes") {
    throw InputError(file, 0, "damaged seal (the first 512 bytes)");
  }
  const auto [actual_sha256, actual_bytes] = digest_after_seal(in);
  if (in.bad()) throw InputError(file, 0, "read error");
  if (actual_bytes != bytes) {
    throw InputError(file, 0, "damaged or truncated: holds " + std::to_string(actual_bytes + kSealBytes) +
                                  " bytes where its seal says " + std::to_string(bytes + kSealBytes));
  }
  if (actual_sha256 != sha256) {
    throw InputError(file, 0, "damaged: its contents do not match the SHA-256 of its seal");
  }
}

}  // namespace ile::data::hdf5
