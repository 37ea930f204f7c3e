#pragma once
// The one HDF5 layer of ILE, for image packs here and checkpoints and bundles in io: one lock around the
// library, its error messages, the seal, checksummed datasets, and the sealed files' writer and reader.
//
// The seal: libhdf5 1.10 crashes on some damaged files while it parses them (tests/fuzz/README.md lists the
// inputs), before any check of ILE's own can run. So every HDF5 file ILE writes starts with a 512-byte HDF5 user
// block, which HDF5 skips, holding the SHA-256 of the rest of the file, and ILE verifies it before libhdf5 reads a
// byte. A damaged file is then a named error, never a crash inside libhdf5.
#include "ile/data/error.h"

#include <H5Cpp.h>

#include <cstdint>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

namespace ile::data::hdf5 {

// The HDF5 library as built by Debian is not thread-safe: every call into it, from any stage, holds this
// session. It also replaces HDF5's printing of its error stack by keeping the innermost message (the cause,
// e.g. "truncated file: eof = ..."), and restores the caller's handler after. Sessions nest in one thread; the
// outermost one keeps the message until it ends.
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

// Runs `work` in an HDF5 session, turning HDF5's exceptions into InputError("<file>: <what>: <HDF5's reason>").
template <typename Work>
auto translate_errors(const std::filesystem::path& file, const std::string& what, Work&& work) {
  const Session session;
  try {
    return work();
  } catch (const H5::Exception& e) {
    throw InputError(file, 0, what + ": " + reason(e));
  }
}

template <typename T>
const H5::PredType& type_of() {
  if constexpr (std::is_same_v<T, float>) return H5::PredType::NATIVE_FLOAT;
  if constexpr (std::is_same_v<T, double>) return H5::PredType::NATIVE_DOUBLE;
  if constexpr (std::is_same_v<T, std::int32_t>) return H5::PredType::NATIVE_INT32;
  if constexpr (std::is_same_v<T, std::int64_t>) return H5::PredType::NATIVE_INT64;
  if constexpr (std::is_same_v<T, std::uint64_t>) return H5::PredType::NATIVE_UINT64;
  if constexpr (std::is_same_v<T, std::uint8_t>) return H5::PredType::NATIVE_UINT8;
}

// Creates dataset `path` of `file` with a Fletcher-32 checksum, so that a flipped byte is an error on reading,
// not a silent change: chunked (a checksum needs chunks) with an unlimited first dimension, so that empty arrays
// work too. Call inside a Session.
void write_checked(H5::H5File& file, const std::string& path, std::vector<hsize_t> dims, const H5::PredType& type,
                   const void* data, std::size_t element_size);
template <typename T>
void write_checked(H5::H5File& file, const std::string& path, const std::vector<hsize_t>& dims, const T* data) {
  write_checked(file, path, dims, type_of<T>(), data, sizeof(T));
}

// A sealed file built in memory (HDF5's core driver), for files written at once (checkpoints, bundles); bytes()
// is its image, for write_file_atomically. HDF5 has no checksum for attributes, so bytes() also stores every
// attribute in the checksummed dataset /attributes, and Reader checks each attribute it reads against it.
class Writer {
 public:
  Writer();
  ~Writer();
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;
  void group(const std::string& path);
  template <typename T>
  void array(const std::string& path, const std::vector<hsize_t>& dims, const T* data) {
    const Session session;  // HDF5's exceptions reach the caller, whose translate_errors names the file
    write_checked(file_, path, dims, data);
  }
  void text(const std::string& path, std::string_view text);  // as a uint8 dataset, so it is checksummed
  void attribute(const std::string& object, const std::string& name, const std::string& value);
  void attribute(const std::string& object, const std::string& name, std::int64_t value);
  std::string bytes();  // sealed

 private:
  H5::H5File file_;
  std::map<std::string, std::string> attributes_;  // "object\tname" -> value, for /attributes
};

// A sealed file read from disk, its seal verified before libhdf5 reads a byte; every error is an InputError
// naming the file.
class Reader {
 public:
  explicit Reader(const std::filesystem::path& file);
  ~Reader();
  Reader(const Reader&) = delete;
  Reader& operator=(const Reader&) = delete;
  bool exists(const std::string& path) const;
  std::vector<hsize_t> dims(const std::string& path) const;
  template <typename T>
  std::vector<T> array(const std::string& path, std::vector<hsize_t>* dims = nullptr) const {
    std::vector<hsize_t> shape = this->dims(path);
    std::vector<T> values(elements(path, shape, sizeof(T)));
    if (!values.empty()) read(path, type_of<T>(), values.data());
    if (dims != nullptr) *dims = shape;
    return values;
  }
  std::string text(const std::string& path) const;
  std::vector<std::string> children(const std::string& group) const;
  bool is_float(const std::string& path) const;
  // Fixed-length strings only: reading a variable-length one follows a heap pointer that a file can aim anywhere.
  std::string string_attribute(const std::string& object, const std::string& name) const;
  std::int64_t int_attribute(const std::string& object, const std::string& name) const;
  bool has_attribute(const std::string& object, const std::string& name) const;
  // A 1-d dataset of `element_size`-byte values that the file stores in full, opened for reads of parts of it
  // (an image pack's pixels). Close it inside a Session.
  H5::DataSet open_stored(const std::string& path, std::size_t element_size,
                          const H5::DSetAccPropList& access = H5::DSetAccPropList::DEFAULT) const;
  const std::filesystem::path& file() const { return path_; }

 private:
  void read_attribute_listing();
  void read(const std::string& path, const H5::PredType& type, void* data) const;
  // The number of elements of `shape`, refused when it overflows or exceeds what the file stores (a damaged
  // shape would otherwise size an allocation of gigabytes), or when the file's element size is not ILE's.
  std::size_t elements(const std::string& path, const std::vector<hsize_t>& shape, std::size_t element_size) const;
  // Throws unless `value` is the checksummed copy of the attribute (files without /attributes: no check).
  void check_attribute(const std::string& object, const std::string& name, const std::string& value) const;
  std::filesystem::path path_;
  H5::H5File file_;
  std::optional<std::map<std::string, std::string>> attributes_;
};

}  // namespace ile::data::hdf5
