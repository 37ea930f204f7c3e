#include "ile/data/hdf5.h"

#include "ile/data/error.h"
#include "ile/data/sha256.h"

#include <algorithm>
#include <array>
#include <limits>
#include <stdexcept>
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

int& session_depth() {  // guarded by library_mutex
  static int depth = 0;
  return depth;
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

// Only the outermost session of a thread installs the handler and starts afresh: an inner one, such as the
// destructor of a Writer unwinding from a failure, must not wipe the reason its caller is about to report.
Session::Session() : lock_(library_mutex()) {
  if (session_depth()++ > 0) return;
  H5Eget_auto2(H5E_DEFAULT, &saved_handler_, &saved_data_);
  H5Eset_auto2(H5E_DEFAULT, record_error_stack, nullptr);
  last_error().clear();
}

Session::~Session() {
  if (--session_depth() == 0) H5Eset_auto2(H5E_DEFAULT, saved_handler_, saved_data_);
}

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
  if (!fs::is_regular_file(file, error))
    throw InputError(file, 0, fs::is_directory(file, error) ? "is a folder, not a file" : "file not found");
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
  // The seal must be exactly what seal_text writes, to its last zero byte of padding.
  if (!(fields >> sha_key >> sha256 >> bytes_key >> bytes) || sha_key != "sha256" || bytes_key != "bytes" ||
      seal != seal_text(sha256, bytes)) {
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

namespace {

constexpr std::size_t kChunkBytes = 1 << 20;

H5::FileAccPropList in_memory() {
  H5::FileAccPropList access;
  access.setCore(16 << 20, false);  // grow by 16 MiB, never touch a file
  return access;
}

// The seal is verified before libhdf5 reads the file, and outside the session: hashing needs no lock.
H5::H5File open_sealed(const std::filesystem::path& file) {
  verify_seal(file);
  return translate_errors(file, "cannot open as HDF5", [&] { return H5::H5File(file.string(), H5F_ACC_RDONLY); });
}

}  // namespace

void write_checked(H5::H5File& file, const std::string& path, std::vector<hsize_t> dims, const H5::PredType& type,
                   const void* data, std::size_t element_size) {
  if (dims.empty()) dims = {1};
  std::vector<hsize_t> max_dims = dims;
  max_dims[0] = H5S_UNLIMITED;
  std::vector<hsize_t> chunk = dims;
  std::size_t row_bytes = element_size;
  for (std::size_t i = 1; i < dims.size(); ++i) row_bytes *= std::max<hsize_t>(1, dims[i]);
  chunk[0] = std::clamp<hsize_t>(kChunkBytes / std::max<std::size_t>(1, row_bytes), 1, std::max<hsize_t>(1, dims[0]));
  for (hsize_t& c : chunk) c = std::max<hsize_t>(1, c);
  H5::DSetCreatPropList properties;
  properties.setChunk(static_cast<int>(chunk.size()), chunk.data());
  properties.setFletcher32();
  const H5::DataSpace space(static_cast<int>(dims.size()), dims.data(), max_dims.data());
  H5::DataSet dataset = file.createDataSet(path, type, space, properties);
  bool empty = false;
  for (hsize_t d : dims) empty = empty || d == 0;
  if (!empty) dataset.write(data, type);
}

Writer::Writer()
    : file_(translate_errors("in-memory.h5", "cannot create", [] {
        return H5::H5File("in-memory.h5", H5F_ACC_TRUNC, H5::FileCreatPropList::DEFAULT, in_memory());
      })) {}

Writer::~Writer() {
  const Session session;
  file_.close();
}

void Writer::group(const std::string& path) {
  translate_errors("in-memory.h5", "cannot create " + path, [&] { file_.createGroup(path); });
}

void Writer::text(const std::string& path, std::string_view text) {
  array(path, {text.size()}, reinterpret_cast<const std::uint8_t*>(text.data()));
}

void Writer::attribute(const std::string& object, const std::string& name, const std::string& value) {
  const Session session;
  const H5::StrType type(H5::PredType::C_S1, std::max<std::size_t>(1, value.size()));
  file_.openGroup(object).createAttribute(name, type, H5::DataSpace()).write(type, value);
  attributes_[object + "\t" + name] = value;
}

void Writer::attribute(const std::string& object, const std::string& name, std::int64_t value) {
  const Session session;
  H5::Attribute attribute = file_.openGroup(object).createAttribute(name, H5::PredType::NATIVE_INT64, H5::DataSpace());
  attribute.write(H5::PredType::NATIVE_INT64, &value);
  attributes_[object + "\t" + name] = std::to_string(value);
}

std::string Writer::bytes() {
  std::string listing;  // one "object<TAB>name<TAB>value" line each; values hold no line breaks
  for (const auto& [key, value] : attributes_) listing += key + "\t" + value + "\n";
  text("/attributes", listing);
  const Session session;
  file_.flush(H5F_SCOPE_GLOBAL);
  const ssize_t size = H5Fget_file_image(file_.getId(), nullptr, 0);
  if (size < 0) throw std::runtime_error("cannot take the image of an in-memory HDF5 file");
  std::string image(static_cast<std::size_t>(size), '\0');
  H5Fget_file_image(file_.getId(), image.data(), image.size());
  seal_image(image);
  return image;
}

Reader::Reader(const std::filesystem::path& file) : path_(file), file_(open_sealed(file)) {
  try {
    read_attribute_listing();
  } catch (...) {
    const Session session;  // the destructor does not run for a failed constructor
    file_.close();
    throw;
  }
}

void Reader::read_attribute_listing() {
  if (!exists("/attributes")) return;
  attributes_.emplace();
  const std::string listing = text("/attributes");
  for (std::size_t start = 0; start < listing.size();) {
    const std::size_t end = listing.find('\n', start);
    const std::string line = listing.substr(start, end == std::string::npos ? std::string::npos : end - start);
    const std::size_t tab = line.find('\t'), second = tab == std::string::npos ? tab : line.find('\t', tab + 1);
    if (second == std::string::npos) throw InputError(path_, 0, "corrupt /attributes listing");
    (*attributes_)[line.substr(0, second)] = line.substr(second + 1);
    if (end == std::string::npos) break;
    start = end + 1;
  }
}

Reader::~Reader() {
  const Session session;
  file_.close();
}

void Reader::check_attribute(const std::string& object, const std::string& name, const std::string& value) const {
  if (!attributes_) return;
  const auto found = attributes_->find(object + "\t" + name);
  if (found == attributes_->end() || found->second != value)
    throw InputError(path_, 0, "attribute " + name + " of " + object +
                             " differs from its checksummed copy: the file is damaged");
}

bool Reader::exists(const std::string& path) const {
  return translate_errors(path_, "cannot read " + path, [&] { return file_.nameExists(path); });
}

std::vector<hsize_t> Reader::dims(const std::string& path) const {
  return translate_errors(path_, "cannot read " + path, [&] {
    if (!file_.nameExists(path)) throw InputError(path_, 0, "no " + path + " in the file");
    const H5::DataSpace space = file_.openDataSet(path).getSpace();
    std::vector<hsize_t> dims(static_cast<std::size_t>(space.getSimpleExtentNdims()));
    space.getSimpleExtentDims(dims.data());
    return dims;
  });
}

std::size_t Reader::elements(const std::string& path, const std::vector<hsize_t>& shape,
                             std::size_t element_size) const {
  std::size_t count = 1;
  for (const hsize_t d : shape) {
    if (d != 0 && count > std::numeric_limits<std::size_t>::max() / element_size / d)
      throw InputError(path_, 0, path + " has an impossible shape (corrupt?)");
    count *= d;
  }
  const hsize_t stored = translate_errors(path_, "cannot read " + path, [&] {
    const H5::DataSet dataset = file_.openDataSet(path);
    // ILE stores every array in its memory type: another element size would make HDF5 convert through a
    // buffer sized by the file's (possibly damaged) type.
    if (dataset.getDataType().getSize() != element_size)
      throw InputError(path_, 0, path + " has " + std::to_string(dataset.getDataType().getSize()) +
                               "-byte elements, not " + std::to_string(element_size) + " (corrupt?)");
    return dataset.getStorageSize();
  });
  if (count * element_size > stored)
    throw InputError(path_, 0, path + " claims " + std::to_string(count * element_size) +
                             " bytes but the file stores " + std::to_string(stored) + " (corrupt or truncated?)");
  return count;
}

void Reader::read(const std::string& path, const H5::PredType& type, void* data) const {
  translate_errors(path_, "cannot read " + path + " (corrupt or truncated?)",
                   [&] { file_.openDataSet(path).read(data, type); });
}

std::string Reader::text(const std::string& path) const {
  const std::vector<std::uint8_t> bytes = array<std::uint8_t>(path);
  return std::string(bytes.begin(), bytes.end());
}

std::vector<std::string> Reader::children(const std::string& group) const {
  return translate_errors(path_, "cannot list " + group, [&] {
    const H5::Group g = file_.openGroup(group);
    std::vector<std::string> names;
    for (hsize_t i = 0; i < g.getNumObjs(); ++i) names.push_back(g.getObjnameByIdx(i));
    return names;
  });
}

bool Reader::is_float(const std::string& path) const {
  return translate_errors(path_, "cannot read " + path,
                          [&] { return file_.openDataSet(path).getTypeClass() == H5T_FLOAT; });
}

H5::DataSet Reader::open_stored(const std::string& path, std::size_t element_size,
                                const H5::DSetAccPropList& access) const {
  const std::vector<hsize_t> shape = dims(path);
  if (shape.size() != 1) throw InputError(path_, 0, path + " is not a list");
  elements(path, shape, element_size);
  return translate_errors(path_, "cannot read " + path, [&] { return file_.openDataSet(path, access); });
}

bool Reader::has_attribute(const std::string& object, const std::string& name) const {
  return translate_errors(path_, "cannot read " + object, [&] { return file_.openGroup(object).attrExists(name); });
}

std::string Reader::string_attribute(const std::string& object, const std::string& name) const {
  const std::string value = translate_errors(path_, "cannot read attribute " + name, [&] {
    const H5::Attribute attribute = file_.openGroup(object).openAttribute(name);
    if (attribute.getTypeClass() != H5T_STRING || attribute.getStrType().isVariableStr())
      throw InputError(path_, 0, "attribute " + name + " of " + object + " is not a fixed-length text");
    std::string value;
    attribute.read(attribute.getStrType(), value);
    return value;
  });
  check_attribute(object, name, value);
  return value;
}

std::int64_t Reader::int_attribute(const std::string& object, const std::string& name) const {
  const std::int64_t value = translate_errors(path_, "cannot read attribute " + name, [&] {
    const H5::Attribute attribute = file_.openGroup(object).openAttribute(name);
    if (attribute.getTypeClass() != H5T_INTEGER)
      throw InputError(path_, 0, "attribute " + name + " of " + object + " is not an integer");
    std::int64_t read = 0;
    attribute.read(H5::PredType::NATIVE_INT64, &read);
    return read;
  });
  check_attribute(object, name, std::to_string(value));
  return value;
}

}  // namespace ile::data::hdf5
