#include "hdf5_file.h"

#include <algorithm>
#include <limits>
#include <stdexcept>

namespace ile::io::hdf5 {
namespace {

constexpr std::size_t kChunkBytes = 1 << 20;

H5::FileAccPropList in_memory() {
  H5::Exception::dontPrint();  // errors become exceptions with their message; no stack dumps on stderr
  H5::FileAccPropList access;
  access.setCore(16 << 20, false);  // grow by 16 MiB, never touch a file
  return access;
}

}  // namespace

Writer::Writer()
    : file_(translate_errors("in-memory.h5", "cannot create", [] {
        return H5::H5File("in-memory.h5", H5F_ACC_TRUNC, H5::FileCreatPropList::DEFAULT, in_memory());
      })) {}

Writer::~Writer() {
  const data::hdf5::Session session;
  file_.close();
}

void Writer::group(const std::string& path) {
  translate_errors("in-memory.h5", "cannot create " + path, [&] { file_.createGroup(path); });
}

void Writer::write(const std::string& path, std::vector<hsize_t> dims, const H5::PredType& type, const void* data,
                   std::size_t element_size) {
  const data::hdf5::Session session;
  if (dims.empty()) dims = {1};
  // Chunked (a checksum needs chunks) with an unlimited first dimension, so that empty arrays work too.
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
  H5::DataSet dataset = file_.createDataSet(path, type, space, properties);
  bool empty = false;
  for (hsize_t d : dims) empty = empty || d == 0;
  if (!empty) dataset.write(data, type);
}

void Writer::text(const std::string& path, std::string_view text) {
  array(path, {text.size()}, reinterpret_cast<const std::uint8_t*>(text.data()));
}

void Writer::attribute(const std::string& object, const std::string& name, const std::string& value) {
  const data::hdf5::Session session;
  const H5::StrType type(H5::PredType::C_S1, std::max<std::size_t>(1, value.size()));
  file_.openGroup(object).createAttribute(name, type, H5::DataSpace()).write(type, value);
  attributes_[object + "\t" + name] = value;
}

void Writer::attribute(const std::string& object, const std::string& name, std::int64_t value) {
  const data::hdf5::Session session;
  H5::Attribute attribute = file_.openGroup(object).createAttribute(name, H5::PredType::NATIVE_INT64, H5::DataSpace());
  attribute.write(H5::PredType::NATIVE_INT64, &value);
  attributes_[object + "\t" + name] = std::to_string(value);
}

std::string Writer::bytes() {
  std::string listing;  // one "object<TAB>name<TAB>value" line each; values hold no line breaks
  for (const auto& [key, value] : attributes_) listing += key + "\t" + value + "\n";
  text("/attributes", listing);
  const data::hdf5::Session session;
  file_.flush(H5F_SCOPE_GLOBAL);
  const ssize_t size = H5Fget_file_image(file_.getId(), nullptr, 0);
  if (size < 0) throw std::runtime_error("cannot take the image of an in-memory HDF5 file");
  std::string image(static_cast<std::size_t>(size), '\0');
  H5Fget_file_image(file_.getId(), image.data(), image.size());
  data::hdf5::seal_image(image);
  return image;
}

namespace {

// The seal is verified before libhdf5 reads the file, and outside the session: hashing needs no lock.
H5::H5File open_sealed(const std::filesystem::path& file) {
  data::hdf5::verify_seal(file);
  return translate_errors(file, "cannot open as HDF5", [&] {
    H5::Exception::dontPrint();
    return H5::H5File(file.string(), H5F_ACC_RDONLY);
  });
}

}  // namespace

Reader::Reader(const std::filesystem::path& file) : path_(file), file_(open_sealed(file)) {
  try {
    read_attribute_listing();
  } catch (...) {
    const data::hdf5::Session session;  // the destructor does not run for a failed constructor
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
    if (second == std::string::npos) throw std::runtime_error(path_.string() + ": corrupt /attributes listing");
    (*attributes_)[line.substr(0, second)] = line.substr(second + 1);
    if (end == std::string::npos) break;
    start = end + 1;
  }
}

Reader::~Reader() {
  const data::hdf5::Session session;
  file_.close();
}

void Reader::check_attribute(const std::string& object, const std::string& name, const std::string& value) const {
  if (!attributes_) return;
  const auto found = attributes_->find(object + "\t" + name);
  if (found == attributes_->end() || found->second != value)
    throw std::runtime_error(path_.string() + ": attribute " + name + " of " + object +
                             " differs from its checksummed copy: the file is damaged");
}

bool Reader::exists(const std::string& path) const {
  return translate_errors(path_, "cannot read " + path, [&] { return file_.nameExists(path); });
}

std::vector<hsize_t> Reader::dims(const std::string& path) const {
  return translate_errors(path_, "cannot read " + path, [&] {
    if (!file_.nameExists(path)) throw std::runtime_error(path_.string() + ": no " + path + " in the file");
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
      throw std::runtime_error(path_.string() + ": " + path + " has an impossible shape (corrupt?)");
    count *= d;
  }
  const hsize_t stored = translate_errors(path_, "cannot read " + path, [&] {
    const H5::DataSet dataset = file_.openDataSet(path);
    // ILE stores every array in its memory type: another element size would make HDF5 convert through a
    // buffer sized by the file's (possibly damaged) type.
    if (dataset.getDataType().getSize() != element_size)
      throw std::runtime_error(path_.string() + ": " + path + " has " + std::to_string(dataset.getDataType().getSize()) +
                               "-byte elements, not " + std::to_string(element_size) + " (corrupt?)");
    return dataset.getStorageSize();
  });
  if (count * element_size > stored)
    throw std::runtime_error(path_.string() + ": " + path + " claims " + std::to_string(count * element_size) +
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

bool Reader::has_attribute(const std::string& object, const std::string& name) const {
  return translate_errors(path_, "cannot read " + object, [&] { return file_.openGroup(object).attrExists(name); });
}

std::string Reader::string_attribute(const std::string& object, const std::string& name) const {
  const std::string value = translate_errors(path_, "cannot read attribute " + name, [&] {
    const H5::Attribute attribute = file_.openGroup(object).openAttribute(name);
    std::string value;
    attribute.read(attribute.getStrType(), value);
    return value;
  });
  check_attribute(object, name, value);
  return value;
}

std::int64_t Reader::int_attribute(const std::string& object, const std::string& name) const {
  const std::int64_t value = translate_errors(path_, "cannot read attribute " + name, [&] {
    std::int64_t read = 0;
    file_.openGroup(object).openAttribute(name).read(H5::PredType::NATIVE_INT64, &read);
    return read;
  });
  check_attribute(object, name, std::to_string(value));
  return value;
}

}  // namespace ile::io::hdf5
