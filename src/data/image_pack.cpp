#include "ile/data/image_pack.h"

#include "ile/data/error.h"
#include "ile/data/hdf5.h"
#include "ile/data/stream.h"

#include <H5Cpp.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <memory>
#include <system_error>
#include <utility>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

const std::string kFormat = "ile-image-pack";
// 2: a Fletcher-32 checksum on every dataset, paths as one newline-separated text. 3: sealed (ile/data/hdf5.h).
constexpr int kVersion = 3;
// Reads bypass the chunk cache (see the ImagePack constructor), so a read costs only its own bytes whatever the
// chunk size; 64 KiB keeps the chunk index small for 100k+ images while wasting little at the end of the file.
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
  hdf5::write_checked(pack, "paths", {paths.size()}, reinterpret_cast<const std::uint8_t*>(paths.data()));
  hdf5::write_checked(pack, "shapes", {count, 3}, shapes.data());
  hdf5::write_checked(pack, "offsets", {count}, offsets.data());
}

void check_format(const hdf5::Reader& pack) {
  std::string format;
  try {
    if (pack.has_attribute("/", "format")) format = pack.string_attribute("/", "format");
  } catch (const InputError&) {  // not a fixed-length text
  }
  if (format != kFormat)
    throw InputError(pack.file(), 0, "not an ILE image pack (no format attribute \"" + kFormat + "\")");
  if (!pack.has_attribute("/", "version"))
    throw InputError(pack.file(), 0, "image pack without an integer version attribute");
  const std::int64_t version = pack.int_attribute("/", "version");
  if (version > kVersion) {
    throw InputError(pack.file(), 0,
                     "image pack version " + std::to_string(version) +
                         " is newer than this build of ILE reads (version " + std::to_string(kVersion) +
                         "); update ILE or pack the images again");
  }
  if (version < kVersion)
    throw InputError(pack.file(), 0, "image pack version " + std::to_string(version) +
                                         " is older than this build of ILE reads; pack the images again with `ile data pack`");
}

std::vector<std::string> split_paths(const std::string& text) {
  std::vector<std::string> paths;
  for (std::size_t start = 0; start < text.size();) {
    const std::size_t end = text.find('\n', start);
    if (end == std::string::npos) break;  // the caller checks the count
    paths.push_back(text.substr(start, end - start));
    start = end + 1;
  }
  return paths;
}

InputError corrupt(const fs::path& file, const std::string& what) {
  return InputError(file, 0, "corrupt image pack: " + what);
}

}  // namespace

struct ImagePack::Storage {
  std::unique_ptr<hdf5::Reader> reader;
  H5::DataSet pixels;                // closed before the reader's file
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
  auto reader = std::make_unique<hdf5::Reader>(file);  // verifies the seal first, without holding the lock
  const hdf5::Session session;
  auto storage = std::make_unique<Storage>();  // closed on failure while the session still holds the lock
  storage->reader = std::move(reader);
  const hdf5::Reader& pack = *storage->reader;
  check_format(pack);
  if (pack.dims("paths").size() != 1) throw corrupt(file, "'paths' is not a text");
  paths_ = split_paths(pack.text("paths"));
  const hsize_t count = paths_.size();
  std::vector<hsize_t> dims;
  storage->shapes = pack.array<std::int32_t>("shapes", &dims);
  if (dims != std::vector<hsize_t>{count, 3}) throw corrupt(file, "'shapes' is not N x 3");
  storage->offsets = pack.array<std::uint64_t>("offsets", &dims);
  if (dims != std::vector<hsize_t>{count}) throw corrupt(file, "'offsets' is not N long");
  // A chunk cache smaller than one chunk makes HDF5 read just the selected bytes of an uncompressed chunk,
  // straight from the file, instead of whole chunks: batches read images in shuffled order anyway.
  storage->pixels = hdf5::translate_errors(file, "cannot read image pack", [&] {
    H5::DSetAccPropList access;
    access.setChunkCache(H5D_CHUNK_CACHE_NSLOTS_DEFAULT, 0, H5D_CHUNK_CACHE_W0_DEFAULT);
    return pack.open_stored("pixels", 1, access);
  });
  const hsize_t pixel_bytes = pack.dims("pixels")[0];

  for (std::size_t i = 0; i < paths_.size(); ++i) {
    if (!index_.emplace(paths_[i], i).second) throw corrupt(file, "path " + paths_[i] + " appears twice");
    const std::int32_t* shape = &storage->shapes[3 * i];
    if (shape[0] <= 0 || shape[1] <= 0 || (shape[2] != 1 && shape[2] != 3)) {
      throw corrupt(file, "image " + paths_[i] + " has an invalid shape");
    }
    const std::uint64_t bytes = std::uint64_t(shape[0]) * std::uint64_t(shape[1]) * std::uint64_t(shape[2]);
    if (storage->offsets[i] > pixel_bytes || bytes > pixel_bytes - storage->offsets[i]) {
      throw corrupt(file, "image " + paths_[i] + " lies beyond the end of 'pixels'");
    }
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
