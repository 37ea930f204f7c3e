#include "ile/data/error.h"
#include "ile/data/fashion_mnist.h"

#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <zlib.h>

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <set>
#include <string>
#include <vector>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

constexpr std::uint32_t kImagesMagic = 0x00000803;
constexpr std::uint32_t kLabelsMagic = 0x00000801;

using ile::TempDir;

void append_uint32(std::string& bytes, std::uint32_t value) {
  for (int shift = 24; shift >= 0; shift -= 8) bytes += static_cast<char>(value >> shift & 0xFF);
}

// Image i is filled with the value i + 1 so that images can be told apart after reading.
std::string idx_images(std::uint32_t magic, std::uint32_t count, std::uint32_t rows = 28,
                       std::uint32_t cols = 28) {
  std::string bytes;
  append_uint32(bytes, magic);
  append_uint32(bytes, count);
  append_uint32(bytes, rows);
  append_uint32(bytes, cols);
  for (std::uint32_t i = 0; i < count; ++i) bytes.append(rows * cols, static_cast<char>(i + 1));
  return bytes;
}

std::string idx_labels(std::uint32_t magic, const std::vector<unsigned char>& labels) {
  std::string bytes;
  append_uint32(bytes, magic);
  append_uint32(bytes, static_cast<std::uint32_t>(labels.size()));
  bytes.append(labels.begin(), labels.end());
  return bytes;
}

fs::path write_plain(const fs::path& file, const std::string& bytes) {
  std::ofstream(file, std::ios::binary) << bytes;
  return file;
}

fs::path write_gzip(const fs::path& file, const std::string& bytes) {
  gzFile gz = gzopen(file.c_str(), "wb");
  EXPECT_NE(gz, nullptr);
  EXPECT_EQ(gzwrite(gz, bytes.data(), static_cast<unsigned>(bytes.size())), static_cast<int>(bytes.size()));
  gzclose(gz);
  return file;
}

// Runs read_idx_pair expecting an InputError; returns its message.
std::string idx_error(const fs::path& images, const fs::path& labels) {
  try {
    read_idx_pair(images, labels);
  } catch (const InputError& error) {
    return error.what();
  }
  ADD_FAILURE() << "read_idx_pair accepted " << images << " and " << labels;
  return "";
}

TEST(ReadIdxPair, ReadsPlainAndGzipFiles) {
  TempDir dir;
  const std::string images = idx_images(kImagesMagic, 3);
  const std::string labels = idx_labels(kLabelsMagic, {3, 0, 9});
  const IdxImages plain =
      read_idx_pair(write_plain(dir.path() / "images", images), write_plain(dir.path() / "labels", labels));
  const IdxImages gzipped = read_idx_pair(write_gzip(dir.path() / "images.gz", images),
                                          write_gzip(dir.path() / "labels.gz", labels));
  for (const IdxImages* idx : {&plain, &gzipped}) {
    ASSERT_EQ(idx->images.size(), 3u);
    EXPECT_EQ(idx->labels, (std::vector<int>{3, 0, 9}));
    for (int i = 0; i < 3; ++i) {
      const cv::Mat& image = idx->images[i];
      EXPECT_EQ(image.type(), CV_8UC1);
      EXPECT_EQ(image.size(), cv::Size(28, 28));
      EXPECT_EQ(image.at<unsigned char>(0, 0), i + 1);
      EXPECT_EQ(image.at<unsigned char>(27, 27), i + 1);
    }
  }
}

TEST(ReadIdxPair, RejectsWrongMagic) {
  TempDir dir;
  const fs::path images = write_gzip(dir.path() / "images.gz", idx_images(kImagesMagic, 2));
  const fs::path labels = write_gzip(dir.path() / "labels.gz", idx_labels(kLabelsMagic, {1, 2}));
  const fs::path labels_as_images = write_gzip(dir.path() / "swapped.gz", idx_images(kLabelsMagic, 2));
  const fs::path images_as_labels =
      write_gzip(dir.path() / "swapped-labels.gz", idx_labels(kImagesMagic, {1, 2}));

  const std::string bad_images = idx_error(labels_as_images, labels);
  EXPECT_NE(bad_images.find(labels_as_images.string() + ": "), std::string::npos) << bad_images;
  EXPECT_NE(bad_images.find("magic number 0x00000801"), std::string::npos) << bad_images;
  const std::string bad_labels = idx_error(images, images_as_labels);
  EXPECT_NE(bad_labels.find(images_as_labels.string() + ": "), std::string::npos) << bad_labels;
}

TEST(ReadIdxPair, RejectsTruncatedFiles) {
  TempDir dir;
  std::string images = idx_images(kImagesMagic, 2);
  images.resize(images.size() - 1);
  const fs::path labels = write_plain(dir.path() / "labels", idx_labels(kLabelsMagic, {1, 2}));
  for (const fs::path& truncated :
       {write_plain(dir.path() / "images", images), write_gzip(dir.path() / "images.gz", images)}) {
    const std::string message = idx_error(truncated, labels);
    EXPECT_NE(message.find(truncated.string() + ": truncated file"), std::string::npos) << message;
  }

  // A gzip stream cut short, as by an interrupted download.
  const fs::path whole = write_gzip(dir.path() / "whole.gz", idx_images(kImagesMagic, 2));
  std::string compressed(fs::file_size(whole), '\0');
  std::ifstream(whole, std::ios::binary).read(compressed.data(), compressed.size());
  const fs::path cut = write_plain(dir.path() / "cut.gz", compressed.substr(0, compressed.size() - 12));
  const std::string message = idx_error(cut, labels);
  EXPECT_NE(message.find(cut.string() + ": truncated file"), std::string::npos) << message;
}

// Found by tests/fuzz: gzread reports a stream cut in its 8-byte trailer only through gzerror.
TEST(ReadIdxPair, RejectsAGzipFileCutInItsTrailer) {
  TempDir dir("ile-test-fashion-mnist");
  const fs::path whole = write_gzip(dir.path() / "whole.gz", idx_images(kImagesMagic, 2));
  std::ifstream in(whole, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const fs::path labels = write_gzip(dir.path() / "labels.gz", idx_labels(kLabelsMagic, {1, 2}));
  for (const std::size_t cut : {1, 4, 8}) {
    const fs::path images = write_plain(dir.path() / ("cut-" + std::to_string(cut) + ".gz"), bytes.substr(0, bytes.size() - cut));
    EXPECT_NE(idx_error(images, labels).find(images.string()), std::string::npos) << cut << " bytes cut";
  }
}

TEST(ReadIdxPair, RejectsCountMismatch) {
  TempDir dir;
  const fs::path images = write_plain(dir.path() / "images", idx_images(kImagesMagic, 3));
  const fs::path labels = write_plain(dir.path() / "labels", idx_labels(kLabelsMagic, {1, 2}));
  const std::string message = idx_error(images, labels);
  EXPECT_NE(message.find(labels.string() + ": holds 2 labels"), std::string::npos) << message;
}

TEST(ReadIdxPair, RejectsOtherSizesLabelsAndMissingFiles) {
  TempDir dir;
  const fs::path images = write_plain(dir.path() / "images", idx_images(kImagesMagic, 2));
  const fs::path labels = write_plain(dir.path() / "labels", idx_labels(kLabelsMagic, {1, 2}));
  const fs::path small = write_plain(dir.path() / "small", idx_images(kImagesMagic, 2, 27, 28));
  const fs::path out_of_range = write_plain(dir.path() / "out-of-range", idx_labels(kLabelsMagic, {1, 10}));

  EXPECT_NE(idx_error(small, labels).find("27x28"), std::string::npos);
  EXPECT_NE(idx_error(images, out_of_range).find(out_of_range.string() + ": item 1 has label 10"),
            std::string::npos);
  EXPECT_NE(idx_error(dir.path() / "missing", labels).find("missing: cannot open"), std::string::npos);
}

// The tests below read the real data set shipped by Debian's dataset-fashion-mnist package.
bool have_fashion_mnist() { return fs::exists(fs::path(kFashionMnistDir) / "train-images-idx3-ubyte.gz"); }

// The index within the IDX file, from an origin such as "train-images-idx3-ubyte.gz #123".
std::size_t item_index(const Sample& sample) {
  return std::stoul(sample.origin.substr(sample.origin.find('#') + 1));
}

std::vector<std::string> origins(const Batch& batch) {
  std::vector<std::string> result;
  for (const Sample& sample : batch) result.push_back(sample.origin);
  return result;
}

TEST(FashionMnistStream, SplitsTenClassesIntoFiveBatches) {
  ASSERT_TRUE(have_fashion_mnist()) << "dataset-fashion-mnist is missing: run scripts/setup.sh";
  const Stream stream = fashion_mnist_stream({});

  EXPECT_EQ(count_train_samples(stream), 60000u);
  EXPECT_EQ(stream.test.size(), 10000u);
  EXPECT_EQ(stream.label_names, fashion_mnist_class_names());
  EXPECT_EQ(stream.label_names.front(), "T-shirt/top");
  EXPECT_EQ(stream.label_names.back(), "Ankle boot");
  EXPECT_EQ(stream.description,
            "fashion-mnist class_incremental: 5 batches of 2 classes, 60000 train, 10000 test");
  ASSERT_EQ(stream.train_batches.size(), 5u);
  for (std::size_t b = 0; b < stream.train_batches.size(); ++b) {
    std::set<int> classes;
    for (const Sample& sample : stream.train_batches[b]) {
      classes.insert(sample.label);
      ASSERT_EQ(sample.image.type(), CV_8UC1);
      ASSERT_EQ(sample.image.size(), cv::Size(28, 28));
      ASSERT_EQ(sample.origin.rfind("train-images-idx3-ubyte.gz #", 0), 0u) << sample.origin;
    }
    EXPECT_EQ(classes, (std::set<int>{2 * static_cast<int>(b), 2 * static_cast<int>(b) + 1}));
    EXPECT_EQ(stream.train_batches[b].size(), 12000u);
  }
  std::set<int> test_classes;
  for (const Sample& sample : stream.test) {
    test_classes.insert(sample.label);
    ASSERT_EQ(sample.image.type(), CV_8UC1);
    ASSERT_EQ(sample.image.size(), cv::Size(28, 28));
  }
  EXPECT_EQ(test_classes.size(), 10u);
}

TEST(FashionMnistStream, TakesTheFirstSamplesOfEachClass) {
  ASSERT_TRUE(have_fashion_mnist()) << "dataset-fashion-mnist is missing: run scripts/setup.sh";
  FashionMnistConfig config;
  config.train_per_class = 7;
  config.test_per_class = 3;
  const Stream stream = fashion_mnist_stream(config);
  const fs::path dir = kFashionMnistDir;
  const IdxImages train =
      read_idx_pair(dir / "train-images-idx3-ubyte.gz", dir / "train-labels-idx1-ubyte.gz");

  ASSERT_EQ(stream.train_batches.size(), 5u);
  for (const Batch& batch : stream.train_batches) {
    ASSERT_EQ(batch.size(), 14u);
    for (const Sample& sample : batch) {
      const std::size_t index = item_index(sample);
      EXPECT_EQ(train.labels[index], sample.label);
      const auto earlier_of_class =
          std::count(train.labels.begin(), train.labels.begin() + index, sample.label);
      EXPECT_LT(earlier_of_class, 7) << sample.origin;
    }
  }
  ASSERT_EQ(stream.test.size(), 30u);
  for (std::size_t i = 1; i < stream.test.size(); ++i)
    EXPECT_LT(item_index(stream.test[i - 1]), item_index(stream.test[i]));
  EXPECT_EQ(stream.description, "fashion-mnist class_incremental: 5 batches of 2 classes, 70 train, 30 test");
}

TEST(FashionMnistStream, ShufflesDeterministicallyBySeed) {
  ASSERT_TRUE(have_fashion_mnist()) << "dataset-fashion-mnist is missing: run scripts/setup.sh";
  FashionMnistConfig config;
  config.train_per_class = 50;
  config.seed = 1;
  const Stream first = fashion_mnist_stream(config);
  const Stream again = fashion_mnist_stream(config);
  config.seed = 2;
  const Stream other = fashion_mnist_stream(config);

  for (std::size_t b = 0; b < first.train_batches.size(); ++b) {
    const std::vector<std::string> order = origins(first.train_batches[b]);
    EXPECT_EQ(order, origins(again.train_batches[b]));
    const std::vector<std::string> other_order = origins(other.train_batches[b]);
    EXPECT_NE(order, other_order);
    EXPECT_EQ(std::set<std::string>(order.begin(), order.end()),
              std::set<std::string>(other_order.begin(), other_order.end()));
  }
}

TEST(FashionMnistStream, EndsWithAPartialBatch) {
  ASSERT_TRUE(have_fashion_mnist()) << "dataset-fashion-mnist is missing: run scripts/setup.sh";
  FashionMnistConfig config;
  config.classes_per_batch = 3;
  config.train_per_class = 1;
  config.test_per_class = 1;
  const Stream stream = fashion_mnist_stream(config);

  ASSERT_EQ(stream.train_batches.size(), 4u);
  ASSERT_EQ(stream.train_batches.back().size(), 1u);
  EXPECT_EQ(stream.train_batches.back().front().label, 9);
  EXPECT_EQ(
      stream.description,
      "fashion-mnist class_incremental: 4 batches of 3 classes (the last of 1 class), 10 train, 10 test");
}

// An IDX training set without images is refused, as a manifest without train rows is.
TEST(FashionMnistStream, RejectsATrainingSetWithoutImages) {
  TempDir dir("ile-test-fashion-mnist");
  write_gzip(dir.path() / "train-images-idx3-ubyte.gz", idx_images(kImagesMagic, 0));
  write_gzip(dir.path() / "train-labels-idx1-ubyte.gz", idx_labels(kLabelsMagic, {}));
  write_gzip(dir.path() / "t10k-images-idx3-ubyte.gz", idx_images(kImagesMagic, 1));
  write_gzip(dir.path() / "t10k-labels-idx1-ubyte.gz", idx_labels(kLabelsMagic, {0}));
  FashionMnistConfig config;
  config.dir = dir.path();
  try {
    fashion_mnist_stream(config);
    FAIL() << "an empty training set was accepted";
  } catch (const InputError& error) {
    EXPECT_EQ(error.file(), dir.path() / "train-images-idx3-ubyte.gz");
    EXPECT_NE(std::string(error.what()).find("holds no images"), std::string::npos) << error.what();
  }
}

TEST(FashionMnistStream, RejectsInvalidConfig) {
  FashionMnistConfig config;
  config.classes_per_batch = 0;
  EXPECT_THROW(fashion_mnist_stream(config), std::invalid_argument);
  config.classes_per_batch = 11;
  EXPECT_THROW(fashion_mnist_stream(config), std::invalid_argument);
  config.classes_per_batch = 2;
  config.dir = "/nonexistent/fashion-mnist";
  EXPECT_THROW(fashion_mnist_stream(config), std::invalid_argument);
}

}  // namespace
}  // namespace ile::data
