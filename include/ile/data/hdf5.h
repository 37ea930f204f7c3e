#pragma once
// What every HDF5 file of ILE shares (image packs here; checkpoints and bundles in io): one lock around the
// library, its error messages, and the seal.
//
// The seal: libhdf5 1.10 crashes on some damaged files while it parses them (tests/fuzz/README.md lists the
// inputs), before any check of ILE's own can run. So every HDF5 file ILE writes starts with a 512-byte HDF5 user
// block, which HDF5 skips, holding the SHA-256 of the rest of the file, and ILE verifies it before libhdf5 reads a
// byte. A damaged file is then a named error, never a crash inside libhdf5.
#include <H5Cpp.h>

#include <filesystem>
#include <mutex>
#include <string>

namespace ile::data::hdf5 {

// The HDF5 library as built by Debian is not thread-safe: every call into it, from any stage, holds this
// session. It also replaces HDF5's printing of its error stack by keeping the innermost message (the cause,
// e.g. "truncated file: eof = ..."), and restores the caller's handler after. Sessions nest in one thread.
class Session {
 public:
  Session();
  ~Session();
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

 private:
  std::unique_lock<std::recursive_mutex> lock_;
  H5E_auto2_t saved_handler_ = nullptr;
  void* saved_data_ = nullptr;
};

// The innermost HDF5 message of the last failure in this session, or else the exception's own.
std::string reason(const H5::Exception& error);

inline constexpr hsize_t kSealBytes = 512;  // the smallest user block HDF5 allows

// File-creation properties that reserve the seal's user block, and the seal that fills it once the file is
// written and closed.
H5::FileCreatPropList sealed_creation();
void seal_file(const std::filesystem::path& file);
// Puts the seal in front of the image of an HDF5 file written without a user block (an in-memory file's image
// never holds one): HDF5 finds a superblock at offset 512 too and reads the file behind it as it was.
void seal_image(std::string& image);
// Throws data::InputError naming the file unless its seal matches its contents. Reads the whole file once
// (SHA-256 runs at about 1.3 GB/s here).
void verify_seal(const std::filesystem::path& file);

}  // namespace ile::data::hdf5
