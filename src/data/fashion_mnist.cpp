#include "ile/data/fashion_mnist.h"

#include "ile/data/error.h"

#include <zlib.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <memory>
#include <random>
#include <stdexcept>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

constexpr std::uint32_t kImagesMagic = 0x00000803;  // unsigned byte, 3 dimensions
constexpr std::uint32_t kLabelsMagic = 0x00000801;  // unsigned byte, 1 dimension
constexpr int kSide = 28;
constexpr int kClassCount = 10;

// Reads an IDX file through zlib, which passes uncompressed files through unchanged.
class IdxReader {
 public:
  explicit IdxReader(const fs::path& file) : file_(file), gz_(gzopen(file.c_str(), "rb"), &gzclose) {
    if (!gz_) throw InputError(file_, 0, std::string("cannot open: ") + std::strerror(errno));
  }

  void read(void* buffer, std::size_t size, const std::string& what) {
    auto* bytes = static_cast<unsigned char*>(buffer);
    std::size_t done = 0;
    while (done < size) {
      // gzread takes an unsigned length, so read in chunks that always fit.
      const unsigned chunk = static_cast<unsigned>(std::min<std::size_t>(size - done, 1u << 30));
      const int got = gzread(gz_.get(), bytes + done, chunk);
      if (got <= 0) fail("inside " + what);
      done += static_cast<std::size_t>(got);
    }
  }

  // IDX integers are big-endian.
  std::uint32_t read_uint32(const std::string& what) {
    std::array<unsigned char, 4> bytes;
    read(bytes.data(), bytes.size(), what);
    return std::uint32_t{bytes[0]} << 24 | std::uint32_t{bytes[1]} << 16 | std::uint32_t{bytes[2]} << 8 |
           std::uint32_t{bytes[3]};
  }

  void expect_magic(std::uint32_t expected, const std::string& kind) {
    const std::uint32_t magic = read_uint32("the header");
    if (magic != expected) {
      throw InputError(
          file_, 0,
          "not an IDX " + kind + " file: magic number " + hex(magic) + ", expected " + hex(expected));
    }
  }

  // Trailing bytes mean the header's count does not describe the file.
  void expect_end(std::size_t items) {
    unsigned char extra;
    const int got = gzread(gz_.get(), &extra, 1);
    int code = Z_OK;
    gzerror(gz_.get(), &code);
    // zlib reports a gzip stream cut short (even in its trailer) as Z_BUF_ERROR at the end.
    if (got < 0 || code == Z_BUF_ERROR) fail("after the " + std::to_string(items) + " items");
    if (got > 0) throw InputError(file_, 0, "unexpected data after the " + std::to_string(items) + " items");
  }

 private:
  // A short read, or zlib's "unexpected end of file" on a cut gzip stream, both mean truncation.
  [[noreturn]] void fail(const std::string& where) {
    int code = Z_OK;
    const char* message = gzerror(gz_.get(), &code);
    if (code == Z_OK || code == Z_BUF_ERROR) throw InputError(file_, 0, "truncated file: ends " + where);
    throw InputError(file_, 0,
                     "read error " + where + ": " + (code == Z_ERRNO ? std::strerror(errno) : message));
  }

  static std::string hex(std::uint32_t value) {
    char text[11];
    std::snprintf(text, sizeof text, "0x%08x", value);
    return text;
  }

  fs::path file_;
  std::unique_ptr<gzFile_s, decltype(&gzclose)> gz_;
};

std::string item_name(std::size_t index) { return "item " + std::to_string(index); }

std::string count_of(int count, const std::string& singular, const std::string& plural) {
  return std::to_string(count) + " " + (count == 1 ? singular : plural);
}

// The first `per_class` items of every class in file order (all of them when `per_class` is 0).
std::vector<std::size_t> first_per_class(const std::vector<int>& labels, std::size_t per_class) {
  std::vector<std::size_t> taken_per_class(kClassCount, 0);
  std::vector<std::size_t> indices;
  for (std::size_t i = 0; i < labels.size(); ++i) {
    std::size_t& taken = taken_per_class[labels[i]];
    if (per_class == 0 || taken < per_class) {
      indices.push_back(i);
      ++taken;
    }
  }
  return indices;
}

Sample make_sample(const IdxImages& idx, std::size_t index, const std::string& file_name) {
  Sample sample;
  sample.image = idx.images[index];
  sample.origin = file_name + " #" + std::to_string(index);
  sample.label = idx.labels[index];
  return sample;
}

void validate(const FashionMnistConfig& config) {
  if (config.classes_per_batch < 1 || config.classes_per_batch > kClassCount) {
    throw std::invalid_argument("fashion-mnist: classes_per_batch must be between 1 and " +
                                std::to_string(kClassCount) + ", got " +
                                std::to_string(config.classes_per_batch));
  }
  if (!fs::is_directory(config.dir)) {
    throw std::invalid_argument("fashion-mnist: directory '" + config.dir.string() + "' (data.dir) not found");
  }
}

}  // namespace

IdxImages read_idx_pair(const fs::path& images_file, const fs::path& labels_file) {
  IdxReader images_reader(images_file);
  IdxReader labels_reader(labels_file);
  images_reader.expect_magic(kImagesMagic, "images");
  labels_reader.expect_magic(kLabelsMagic, "labels");
  const std::size_t image_count = images_reader.read_uint32("the image count");
  const std::uint32_t rows = images_reader.read_uint32("the row count");
  const std::uint32_t cols = images_reader.read_uint32("the column count");
  const std::size_t label_count = labels_reader.read_uint32("the label count");
  if (rows != kSide || cols != kSide) {
    throw InputError(images_file, 0,
                     "images are " + std::to_string(rows) + "x" + std::to_string(cols) + ", expected 28x28");
  }
  if (label_count != image_count) {
    throw InputError(labels_file, 0,
                     "holds " + std::to_string(label_count) + " labels but " + images_file.string() +
                         " holds " + std::to_string(image_count) + " images");
  }

  // One Mat per image, read as it comes: a corrupt count fails as a truncated file, not as a huge allocation.
  IdxImages idx;
  for (std::size_t i = 0; i < image_count; ++i) {
    cv::Mat image(kSide, kSide, CV_8UC1);
    images_reader.read(image.data, image.total(), item_name(i));
    idx.images.push_back(image);
  }
  images_reader.expect_end(image_count);

  std::vector<unsigned char> labels(label_count);
  labels_reader.read(labels.data(), labels.size(), "the labels");
  labels_reader.expect_end(label_count);
  idx.labels.reserve(label_count);
  for (std::size_t i = 0; i < label_count; ++i) {
    if (labels[i] >= kClassCount) {
      throw InputError(labels_file, 0,
                       item_name(i) + " has label " + std::to_string(labels[i]) + ", expected 0-9");
    }
    idx.labels.push_back(labels[i]);
  }
  return idx;
}

Stream fashion_mnist_stream(const FashionMnistConfig& config) {
  validate(config);
  const std::string train_images_name = "train-images-idx3-ubyte.gz";
  const std::string test_images_name = "t10k-images-idx3-ubyte.gz";
  const IdxImages train =
      read_idx_pair(config.dir / train_images_name, config.dir / "train-labels-idx1-ubyte.gz");
  const IdxImages test =
      read_idx_pair(config.dir / test_images_name, config.dir / "t10k-labels-idx1-ubyte.gz");
  if (train.images.empty()) throw InputError(config.dir / train_images_name, 0, "holds no images: nothing to learn");
  if (test.images.empty()) throw InputError(config.dir / test_images_name, 0, "holds no images: nothing to test");

  Stream stream;
  stream.label_names = fashion_mnist_class_names();
  const int batch_count = (kClassCount + config.classes_per_batch - 1) / config.classes_per_batch;
  stream.train_batches.resize(batch_count);
  for (std::size_t index : first_per_class(train.labels, config.train_per_class)) {
    stream.train_batches[train.labels[index] / config.classes_per_batch].push_back(
        make_sample(train, index, train_images_name));
  }
  std::mt19937_64 rng(config.seed);
  for (Batch& batch : stream.train_batches) std::shuffle(batch.begin(), batch.end(), rng);
  for (std::size_t index : first_per_class(test.labels, config.test_per_class)) {
    stream.test.push_back(make_sample(test, index, test_images_name));
  }

  const int last_batch_classes = kClassCount - (batch_count - 1) * config.classes_per_batch;
  stream.description = "fashion-mnist class_incremental: " + count_of(batch_count, "batch", "batches") +
                       " of " + count_of(config.classes_per_batch, "class", "classes");
  if (last_batch_classes != config.classes_per_batch) {
    stream.description += " (the last of " + count_of(last_batch_classes, "class", "classes") + ")";
  }
  stream.description += ", " + std::to_string(count_train_samples(stream)) + " train, " +
                        std::to_string(stream.test.size()) + " test";
  return stream;
}

const std::vector<std::string>& fashion_mnist_class_names() {
  static const std::vector<std::string> names = {"T-shirt/top", "Trouser", "Pullover", "Dress", "Coat",
                                                 "Sandal",      "Shirt",   "Sneaker",  "Bag",   "Ankle boot"};
  return names;
}

}  // namespace ile::data
