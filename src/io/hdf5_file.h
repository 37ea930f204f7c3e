#pragma once
// HDF5 files of the io stage (checkpoints, bundles), sealed as ile/data/hdf5.h describes: written in memory and
// then to disk atomically, every dataset chunked with a Fletcher-32 checksum so that a flipped byte is an error on reading, not a silent
// change. HDF5 has no checksum for attributes, so the writer also stores every attribute in the checksummed
// dataset /attributes, and the reader checks each attribute it reads against that copy. Private to src/io.
#include "ile/data/hdf5.h"
#include "ile/memory/cluster_memory.h"

#include <ATen/core/Tensor.h>
#include <H5Cpp.h>

#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

namespace ile::io::hdf5 {

template <typename T>
const H5::PredType& type_of() {
  if constexpr (std::is_same_v<T, float>) return H5::PredType::NATIVE_FLOAT;
  if constexpr (std::is_same_v<T, double>) return H5::PredType::NATIVE_DOUBLE;
  if constexpr (std::is_same_v<T, std::int32_t>) return H5::PredType::NATIVE_INT32;
  if constexpr (std::is_same_v<T, std::int64_t>) return H5::PredType::NATIVE_INT64;
  if constexpr (std::is_same_v<T, std::uint64_t>) return H5::PredType::NATIVE_UINT64;
  if constexpr (std::is_same_v<T, std::uint8_t>) return H5::PredType::NATIVE_UINT8;
}

// A file built in memory (HDF5's core driver); bytes() is its image, for write_file_atomically.
class Writer {
 public:
  Writer();
  ~Writer();
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;
  void group(const std::string& path);
  template <typename T>
  void array(const std::string& path, const std::vector<hsize_t>& dims, const T* data) {
    write(path, dims, type_of<T>(), data, sizeof(T));
  }
  void text(const std::string& path, std::string_view text);  // as a uint8 dataset, so it is checksummed
  void attribute(const std::string& object, const std::string& name, const std::string& value);
  void attribute(const std::string& object, const std::string& name, std::int64_t value);
  std::string bytes();  // sealed

 private:
  void write(const std::string& path, std::vector<hsize_t> dims, const H5::PredType& type, const void* data,
             std::size_t element_size);
  H5::H5File file_;
  std::map<std::string, std::string> attributes_;  // "object\tname" -> value, for /attributes
};

// A file read from disk, its seal verified first; every error names the file.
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
  std::string string_attribute(const std::string& object, const std::string& name) const;
  std::int64_t int_attribute(const std::string& object, const std::string& name) const;
  bool has_attribute(const std::string& object, const std::string& name) const;
  const std::filesystem::path& file() const { return path_; }

 private:
  void read_attribute_listing();
  void read(const std::string& path, const H5::PredType& type, void* data) const;
  // The number of elements of `shape`, refused when it overflows or exceeds what the file stores (a damaged
  // shape would otherwise size an allocation of gigabytes).
  std::size_t elements(const std::string& path, const std::vector<hsize_t>& shape, std::size_t element_size) const;
  // Throws unless `value` is the checksummed copy of the attribute (files without /attributes: no check).
  void check_attribute(const std::string& object, const std::string& name, const std::string& value) const;
  std::filesystem::path path_;
  H5::H5File file_;
  std::optional<std::map<std::string, std::string>> attributes_;
};

// Runs `work` in an HDF5 session, turning HDF5's exceptions into std::runtime_error("<file>: <what>: <HDF5's reason>").
template <typename Work>
auto translate_errors(const std::filesystem::path& file, const std::string& what, Work&& work) {
  const data::hdf5::Session session;
  try {
    return work();
  } catch (const H5::Exception& e) {
    throw std::runtime_error(file.string() + ": " + what + ": " + e.getFuncName() + ": " + e.getDetailMsg());
  }
}

// The memory's state under `group` (centroids, labels, scores, view_ids, orders, counters, generator);
// shared by checkpoints and bundles. Implemented in checkpoint.cpp.
void write_memory_state(Writer& out, const std::string& group, const memory::MemoryState& state);
memory::MemoryState read_memory_state(const Reader& in, const std::string& group);

// A network's tensors by name (float or int64) under `group`, its arch as the group's attribute; shared by
// checkpoints and bundles. Implemented in checkpoint.cpp.
using NamedTensors = std::vector<std::pair<std::string, at::Tensor>>;
void write_encoder_tensors(Writer& out, const std::string& group, const std::string& arch, const NamedTensors& tensors);
// The arch and the tensors.
std::pair<std::string, NamedTensors> read_encoder_tensors(const Reader& in, const std::string& group);

}  // namespace ile::io::hdf5
