#include "ile/data/image_pack.h"

#include "ile/data/error.h"
#include "ile/data/hdf5.h"
#include "ile/data/stream.h"

#include <H5Cpp.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <system_error>
#include <utility>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

const std::string kFormat = "ile-image-pack";
// 2: a Fletcher-32 checksum on every dataset, paths as one newline-separated text. 3: sealed (ile/data/hdf5.h).
constexpr int kVersion = 3;
// Reads bypass the chunk cache (see open_pixels), so a read costs only its own bytes whatever the chunk
// size; 256 KiB keeps the chunk index small for 100k+ images while wasting little at the end of the file.
// A read checks whole chunks: small ones keep reading one image cheap.
constexpr hsize_t kChunkBytes = 64 * 1024;

struct PackEntry {
  std::string relative_path;  // '/'-separated, as stored and looked up
  fs::path file;
};

bool is_image_file(const fs::path& file) {
  std::string extension = file.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return extension == ".png" || extension == ".jpg" || extension == ".jpeg" || extension == ".bmp";
}

std::vector<PackEntry> find_images(const fs::path& root) {
  std::error_code error;
  if (!fs::is_directory(root, error)) throw InputError(root, 0, "image folder not found");
  std::vector<PackEntry> entries;
  for (const fs::directory_entry& entry : fs::recursive_directory_iterator(root)) {
    if (entry.is_regular_file() && is_image_file(entry.path())) {
      entries.push_back({entry.path().lexically_relative(root).generic_string(), entry.path()});
    }
  }
  if (entries.empty()) throw InputError(root, 0, "no images (.png, .jpg, .jpeg, .bmp) under this folder");
  std::sort(entries.begin(), entries.end(),
            [](const PackEntry& a, const PackEntry& b) { return a.relative_path < b.relative_path; });
  return entries;
}

// Appends bytes to the extendible `pixels` dataset in whole chunks, so that each chunk is written once.
class PixelAppender {
 public:
  explicit PixelAppender(H5::DataSet dataset) : dataset_(std::move(dataset)) {}

  std::uint64_t size() const { return written_ + buffer_.size(); }

  // load_image returns freshly decoded images, which are continuous.
  void append(const cv::Mat& image) {
    buffer_.insert(buffer_.end(), image.datastart, image.dataend);
    if (buffer_.size() >= kChunkBytes) flush(buffer_.size() / kChunkBytes * kChunkBytes);
  }

  void finish() { flush(buffer_.size()); }

 private:
  void flush(hsize_t bytes) {
    if (bytes == 0) return;
    const hsize_t start = written_;
    const hsize_t new_size = written_ + bytes;
    dataset_.extend(&new_size);
    H5::DataSpace file_space = dataset_.getSpace();
    file_space.selectHyperslab(H5S_SELECT_SET, &bytes, &start);
    dataset_.write(buffer_.data(), H5::PredType::NATIVE_UINT8, H5::DataSpace(1, &bytes), file_space);
    buffer_.erase(buffer_.begin(), buffer_.begin() + static_cast<std::ptrdiff_t>(bytes));
    written_ = new_size;
  }

  H5::DataSet dataset_;
  std::vector<unsigned char> buffer_;
  std::uint64_t written_ = 0;
};

// A dataset with a Fletcher-32 checksum (which needs chunks; one chunk here, empty ones included).
void write_checked(H5::H5File& pack, const std::string& name, const H5::PredType& file_type,
                   const H5::PredType& memory_type, std::vector<hsize_t> dims, const void* data) {
  std::vector<hsize_t> chunk = dims;
  for (hsize_t& c : chunk) c = std::max<hsize_t>(1, c);
  H5::DSetCreatPropList properties;
  properties.setChunk(static_cast<int>(chunk.size()), chunk.data());
  properties.setFletcher32();
  std::vector<hsize_t> max_dims = dims;
  max_dims[0] = H5S_UNLIMITED;
  H5::DataSet dataset =
      pack.createDataSet(name, file_type, H5::DataSpace(static_cast<int>(dims.size()), dims.data(), max_dims.data()),
                         properties);
  if (dims[0] > 0) dataset.write(data, memory_type);
}

void write_pack_file(const std::vector<PackEntry>& entries, const fs::path& file,
                     const Progress& progress) {
  H5::H5File pack(file.string(), H5F_ACC_TRUNC, hdf5::sealed_creation());
  const H5::DataSpace scalar(H5S_SCALAR);
  // Fixed-length: reading a variable-length string follows a heap pointer that a damaged file can aim anywhere.
  const H5::StrType string_type(H5::PredType::C_S1, kFormat.size());
  pack.createAttribute("format", string_type, scalar).write(string_type, kFormat);
  pack.createAttribute("version", H5::PredType::STD_I32LE, scalar).write(H5::PredType::NATIVE_INT, &kVersion);

  H5::DSetCreatPropList layout;
  layout.setChunk(1, &kChunkBytes);
  layout.setFillTime(H5D_FILL_TIME_NEVER);  // every byte gets written
  layout.setFletcher32();
  const hsize_t no_bytes = 0;
  const hsize_t unlimited = H5S_UNLIMITED;
  PixelAppender pixels(
      pack.createDataSet("pixels", H5::PredType::STD_U8LE, H5::DataSpace(1, &no_bytes, &unlimited), layout));

  std::vector<std::int32_t> shapes;
  std::vector<std::uint64_t> offsets;
  std::string paths;
  std::size_t packed = 0;
  for (const PackEntry& entry : entries) {
    Sample sample;
    sample.path = entry.file.string();
    sample.origin = sample.path;
    if (entry.relative_path.find('\n') != std::string::npos)
      throw InputError(entry.file, 0, "a file name with a line break cannot be packed");
    const cv::Mat image = load_image(sample);
    shapes.insert(shapes.end(), {image.rows, image.cols, image.channels()});
    offsets.push_back(pixels.size());
    paths += entry.relative_path + '\n';
    pixels.append(image);
    if (progress) progress(++packed, entries.size());
  }
  pixels.finish();

  const hsize_t count = entries.size();
  write_checked(pack, "paths", H5::PredType::STD_U8LE, H5::PredType::NATIVE_UINT8, {paths.size()}, paths.data());
  write_checked(pack, "shapes", H5::PredType::STD_I32LE, H5::PredType::NATIVE_INT32, {count, 3}, shapes.data());
  write_checked(pack, "offsets", H5::PredType::STD_U64LE, H5::PredType::NATIVE_UINT64, {count}, offsets.data());
}

std::vector<hsize_t> dimensions(const H5::DataSet& dataset) {
  const H5::DataSpace space = dataset.getSpace();
  std::vector<hsize_t> dims(static_cast<std::size_t>(space.getSimpleExtentNdims()));
  space.getSimpleExtentDims(dims.data());
  return dims;
}

std::string read_string_attribute(const H5::H5File& pack, const std::string& name) {
  if (!pack.attrExists(name)) return {};
  const H5::Attribute attribute = pack.openAttribute(name);
  if (attribute.getTypeClass() != H5T_STRING || attribute.getStrType().isVariableStr()) return {};
  std::string value;
  attribute.read(attribute.getStrType(), value);
  return value;
}

void check_format(const H5::H5File& pack, const fs::path& file) {
  const std::string not_a_pack = "not an ILE image pack (no format attribute \"" + kFormat + "\")";
  if (read_string_attribute(pack, "format") != kFormat) throw InputError(file, 0, not_a_pack);
  if (!pack.attrExists("version") || pack.openAttribute("version").getTypeClass() != H5T_INTEGER) {
    throw InputError(file, 0, "image pack without an integer version attribute");
  }
  int version = 0;
  pack.openAttribute("version").read(H5::PredType::NATIVE_INT, &version);
  if (version > kVersion) {
    throw InputError(file, 0,
                     "image pack version " + std::to_string(version) +
                         " is newer than this build of ILE reads (version " + std::to_string(kVersion) +
                         "); update ILE or pack the images again");
  }
  if (version < kVersion)
    throw InputError(file, 0, "image pack version " + std::to_string(version) +
                                  " is older than this build of ILE reads; pack the images again with `ile data pack`");
}

H5::DataSet open_dataset(const H5::H5File& pack, const fs::path& file, const std::string& name,
                         const H5::DSetAccPropList& access = H5::DSetAccPropList::DEFAULT) {
  if (!pack.nameExists(name)) throw InputError(file, 0, "incomplete image pack: no dataset '" + name + "'");
  return pack.openDataSet(name, access);
}

// A chunk cache smaller than one chunk makes HDF5 read just the selected bytes of an uncompressed chunk,
// straight from the file, instead of whole chunks: batches read images in shuffled order anyway.
H5::DataSet open_pixels(const H5::H5File& pack, const fs::path& file) {
  H5::DSetAccPropList access;
  access.setChunkCache(H5D_CHUNK_CACHE_NSLOTS_DEFAULT, 0, H5D_CHUNK_CACHE_W0_DEFAULT);
  return open_dataset(pack, file, "pixels", access);
}

std::vector<std::string> read_paths(const H5::DataSet& dataset) {
  std::string text(dimensions(dataset)[0], '\0');
  if (!text.empty()) dataset.read(text.data(), H5::PredType::NATIVE_UINT8);
  std::vector<std::string> paths;
  for (std::size_t start = 0; start < text.size();) {
    const std::size_t end = text.find('\n', start);
    if (end == std::string::npos) break;  // read_paths' caller checks the count
    paths.push_back(text.substr(start, end - start));
    start = end + 1;
  }
  return paths;
}

InputError corrupt(const fs::path& file, const std::string& what) {
  return InputError(file, 0, "corrupt image pack: " + what);
}

// libhdf5 reads a dataset's stored bytes by its file type: a damaged type or storage size makes it read past its
// own buffers (found by fuzzing), so both are checked against what ILE wrote before any read.
void require_stored(const H5::DataSet& dataset, const fs::path& file, const std::string& name,
                    std::size_t element_bytes) {
  if (dataset.getDataType().getSize() != element_bytes)
    throw corrupt(file, "'" + name + "' does not hold " + std::to_string(element_bytes) + "-byte values");
  hsize_t elements = 1;
  for (hsize_t extent : dimensions(dataset)) elements *= extent;
  if (elements * element_bytes > dataset.getStorageSize())
    throw corrupt(file, "'" + name + "' is longer than the file stores");
}

}  // namespace

struct ImagePack::Storage {
  H5::H5File pack;
  H5::DataSet pixels;
  std::vector<std::int32_t> shapes;  // rows, cols, channels of each image
  std::vector<std::uint64_t> offsets;
};

std::size_t write_image_pack(const fs::path& root, const fs::path& out, const Progress& progress) {
  const std::vector<PackEntry> entries = find_images(root);
  const fs::path temporary = out.string() + ".tmp-" + std::to_string(::getpid());
  try {
    {
      hdf5::Session session;
      try {
        write_pack_file(entries, temporary, progress);
      } catch (const H5::Exception& error) {
        throw InputError(out, 0, "cannot write image pack: " + hdf5::reason(error));
      }
    }
    hdf5::seal_file(temporary);
    std::error_code error;
    fs::rename(temporary, out, error);
    if (error) throw InputError(out, 0, "cannot move the finished pack into place: " + error.message());
  } catch (...) {
    std::error_code ignored;
    fs::remove(temporary, ignored);
    throw;
  }
  return entries.size();
}

ImagePack::ImagePack(const fs::path& file) : file_(file) {
  std::error_code error;
  if (!fs::is_regular_file(file, error)) throw InputError(file, 0, "image pack not found");
  hdf5::verify_seal(file);
  hdf5::Session session;
  auto storage = std::make_unique<Storage>();  // closed on failure while the session still holds the lock
  try {
    if (!H5::H5File::isHdf5(file.string())) {
      throw InputError(file, 0, "not an HDF5 file, so not an image pack");
    }
    storage->pack.openFile(file.string(), H5F_ACC_RDONLY);
    check_format(storage->pack, file);
    const H5::DataSet paths = open_dataset(storage->pack, file, "paths");
    const H5::DataSet shapes = open_dataset(storage->pack, file, "shapes");
    const H5::DataSet offsets = open_dataset(storage->pack, file, "offsets");
    storage->pixels = open_pixels(storage->pack, file);

    if (dimensions(paths).size() != 1) throw corrupt(file, "'paths' is not a text");
    require_stored(paths, file, "paths", 1);
    paths_ = read_paths(paths);
    const hsize_t count = paths_.size();
    if (dimensions(shapes) != std::vector<hsize_t>{count, 3}) throw corrupt(file, "'shapes' is not N x 3");
    if (dimensions(offsets) != std::vector<hsize_t>{count}) throw corrupt(file, "'offsets' is not N long");
    require_stored(shapes, file, "shapes", 4);
    require_stored(offsets, file, "offsets", 8);
    const std::vector<hsize_t> pixel_dims = dimensions(storage->pixels);
    if (pixel_dims.size() != 1) throw corrupt(file, "'pixels' is not a byte list");
    require_stored(storage->pixels, file, "pixels", 1);

    storage->shapes.resize(count * 3);
    shapes.read(storage->shapes.data(), H5::PredType::NATIVE_INT32);
    storage->offsets.resize(count);
    offsets.read(storage->offsets.data(), H5::PredType::NATIVE_UINT64);

    for (std::size_t i = 0; i < paths_.size(); ++i) {
      if (!index_.emplace(paths_[i], i).second) throw corrupt(file, "path " + paths_[i] + " appears twice");
      const std::int32_t* shape = &storage->shapes[3 * i];
      if (shape[0] <= 0 || shape[1] <= 0 || (shape[2] != 1 && shape[2] != 3)) {
        throw corrupt(file, "image " + paths_[i] + " has an invalid shape");
      }
      const std::uint64_t bytes = std::uint64_t(shape[0]) * std::uint64_t(shape[1]) * std::uint64_t(shape[2]);
      if (storage->offsets[i] > pixel_dims[0] || bytes > pixel_dims[0] - storage->offsets[i]) {
        throw corrupt(file, "image " + paths_[i] + " lies beyond the end of 'pixels'");
      }
    }
  } catch (const H5::Exception& h5_error) {
    throw InputError(file, 0, "cannot read image pack: " + hdf5::reason(h5_error));
  }
  storage_ = std::move(storage);
}

ImagePack::~ImagePack() {
  hdf5::Session session;
  storage_.reset();
}

cv::Mat ImagePack::read(const std::string& relative_path) const {
  const auto found = index_.find(relative_path);
  if (found == index_.end()) throw InputError(file_, 0, "pack holds no image " + relative_path);
  return read(found->second);
}

cv::Mat ImagePack::read(std::size_t index) const {
  if (index >= paths_.size()) {
    throw std::out_of_range("image index " + std::to_string(index) + " is beyond pack " + file_.string() +
                            " of " + std::to_string(paths_.size()) + " images");
  }
  const std::int32_t* shape = &storage_->shapes[3 * index];
  cv::Mat image(shape[0], shape[1], CV_8UC(shape[2]));
  hdf5::Session session;
  try {
    const hsize_t start = storage_->offsets[index];
    const hsize_t bytes = image.total() * image.elemSize();
    H5::DataSpace file_space = storage_->pixels.getSpace();
    file_space.selectHyperslab(H5S_SELECT_SET, &bytes, &start);
    storage_->pixels.read(image.data, H5::PredType::NATIVE_UINT8, H5::DataSpace(1, &bytes), file_space);
  } catch (const H5::Exception& error) {
    throw InputError(file_, 0, "cannot read image " + paths_[index] + ": " + hdf5::reason(error));
  }
  return image;
}

}  // namespace ile::data
