#include "ile/data/error.h"
#include "ile/data/hdf5.h"
#include "ile/data/image_pack.h"
#include "ile/data/stream.h"

#include "ile/data/temp_dir.h"
#include "support.h"

#include <H5Cpp.h>
#include <gtest/gtest.h>
#include <zlib.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <utility>
#include <vector>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

using ile::TempDir;

using ile::testing::write_file;

std::string read_file(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

cv::Mat random_image(int rows, int cols, int type) {
  cv::Mat image(rows, cols, type);
  cv::randu(image, 0, 256);
  return image;
}

void append_big_endian(std::string& bytes, std::uint32_t value) {
  for (int shift = 24; shift >= 0; shift -= 8) bytes.push_back(static_cast<char>((value >> shift) & 0xFF));
}

void append_png_chunk(std::string& png, const std::string& type, const std::string& data) {
  append_big_endian(png, static_cast<std::uint32_t>(data.size()));
  const std::string body = type + data;
  png += body;
  append_big_endian(png, static_cast<std::uint32_t>(crc32(0, reinterpret_cast<const Bytef*>(body.data()),
                                                          static_cast<uInt>(body.size()))));
}

// OpenCV cannot write gray + alpha PNGs, so this builds one by hand: 8-bit, colour type 4, unfiltered rows.
void write_gray_alpha_png(const fs::path& file, int rows, int cols) {
  std::string ihdr;
  append_big_endian(ihdr, static_cast<std::uint32_t>(cols));
  append_big_endian(ihdr, static_cast<std::uint32_t>(rows));
  ihdr += std::string{8, 4, 0, 0, 0};  // bit depth, colour type, compression, filter, interlace
  std::string scanlines;
  for (int y = 0; y < rows; ++y) {
    scanlines.push_back(0);  // filter type: none
    for (int x = 0; x < cols; ++x) {
      scanlines.push_back(static_cast<char>(x * 7 + y * 3));
      scanlines.push_back(static_cast<char>(255 - x));
    }
  }
  uLongf packed_size = compressBound(static_cast<uLong>(scanlines.size()));
  std::string packed(packed_size, '\0');
  ASSERT_EQ(compress(reinterpret_cast<Bytef*>(packed.data()), &packed_size,
                     reinterpret_cast<const Bytef*>(scanlines.data()), static_cast<uLong>(scanlines.size())),
            Z_OK);
  packed.resize(packed_size);

  std::string png = "\x89PNG\r\n\x1a\n";
  append_png_chunk(png, "IHDR", ihdr);
  append_png_chunk(png, "IDAT", packed);
  append_png_chunk(png, "IEND", "");
  write_file(file, png);
}

cv::Mat decode_like_training(const fs::path& file) {
  Sample sample;
  sample.path = file.string();
  sample.origin = sample.path;
  return load_image(sample);
}

void expect_identical(const cv::Mat& actual, const cv::Mat& expected, const std::string& what) {
  ASSERT_EQ(actual.type(), expected.type()) << what;
  ASSERT_EQ(actual.size(), expected.size()) << what;
  EXPECT_EQ(cv::norm(actual, expected, cv::NORM_INF), 0.0) << what;
}

// Runs `action`, which must throw InputError about `file` whose text contains `message`.
template <typename Action>
void expect_input_error(Action action, const fs::path& file, const std::string& message) {
  try {
    action();
    ADD_FAILURE() << "no error for " << file;
  } catch (const InputError& error) {
    EXPECT_EQ(error.file(), file) << error.what();
    EXPECT_NE(std::string(error.what()).find(file.string() + ": "), std::string::npos) << error.what();
    EXPECT_NE(std::string(error.what()).find(message), std::string::npos) << error.what();
  }
}

// A folder of images in nested folders, in every kind the pack has to reproduce, plus files it must skip.
class ImagePackTest : public ::testing::Test {
 protected:
  ImagePackTest() {
    fs::create_directories(root() / "s1" / "o2");
    fs::create_directories(root() / "s2");
    cv::imwrite((root() / "s1" / "o2" / "gray.png").string(), random_image(9, 13, CV_8UC1));
    cv::imwrite((root() / "s1" / "colour.png").string(), random_image(16, 11, CV_8UC3));
    cv::imwrite((root() / "s2" / "alpha.PNG").string(), random_image(7, 5, CV_8UC4));
    write_gray_alpha_png(root() / "s2" / "gray_alpha.png", 6, 10);
    cv::imwrite((root() / "s2" / "photo.jpg").string(), random_image(24, 32, CV_8UC3));
    cv::imwrite((root() / "bitmap.bmp").string(), random_image(4, 4, CV_8UC3));
    write_file(root() / "s1" / "notes.txt", "not an image\n");
    fs::create_directories(out_dir());
  }

  fs::path root() const { return dir_.path() / "images"; }
  fs::path out_dir() const { return dir_.path() / "packs"; }
  fs::path pack_file() const { return out_dir() / "images.h5"; }
  std::vector<std::string> expected_paths() const {
    return {"bitmap.bmp",   "s1/colour.png",     "s1/o2/gray.png",
            "s2/alpha.PNG", "s2/gray_alpha.png", "s2/photo.jpg"};
  }

 private:
  TempDir dir_{"ile-image-pack"};
};

TEST_F(ImagePackTest, ReproducesTrainingDecodesByteForByte) {
  std::vector<std::pair<std::size_t, std::size_t>> calls;
  const std::size_t count = write_image_pack(
      root(), pack_file(), [&](std::size_t done, std::size_t total) { calls.emplace_back(done, total); });
  EXPECT_EQ(count, 6u);
  ASSERT_EQ(calls.size(), 6u);
  for (std::size_t i = 0; i < calls.size(); ++i) EXPECT_EQ(calls[i], std::make_pair(i + 1, std::size_t{6}));

  const ImagePack pack(pack_file());
  EXPECT_EQ(pack.file(), pack_file());
  EXPECT_EQ(pack.size(), 6u);
  EXPECT_EQ(pack.paths(), expected_paths()) << "relative, '/'-separated and sorted";
  for (std::size_t i = 0; i < pack.size(); ++i) {
    const std::string& path = pack.paths()[i];
    EXPECT_TRUE(pack.contains(path));
    const cv::Mat expected = decode_like_training(root() / path);
    expect_identical(pack.read(path), expected, path);
    expect_identical(pack.read(i), expected, path + " by index");
  }
  EXPECT_FALSE(pack.contains("notes.txt"));
  EXPECT_FALSE(pack.contains("gray.png"));
  EXPECT_EQ(pack.read("s1/o2/gray.png").type(), CV_8UC1);
  EXPECT_EQ(pack.read("s2/alpha.PNG").type(), CV_8UC3) << "alpha is dropped as in training";
  EXPECT_EQ(pack.read("s2/gray_alpha.png").type(), CV_8UC3) << "OpenCV decodes gray + alpha as BGRA";
  EXPECT_THROW(pack.read(pack.size()), std::out_of_range);
  EXPECT_EQ(std::distance(fs::directory_iterator(out_dir()), fs::directory_iterator()), 1)
      << "only the pack, no temporary file";
}

TEST_F(ImagePackTest, NamesThePackForAMissingPath) {
  write_image_pack(root(), pack_file());
  const ImagePack pack(pack_file());
  expect_input_error([&] { pack.read("s1/o9/missing.png"); }, pack_file(),
                     "holds no image s1/o9/missing.png");
}

TEST_F(ImagePackTest, OverwritesAnExistingPack) {
  write_image_pack(root(), pack_file());
  fs::remove_all(root() / "s2");
  const cv::Mat replaced = random_image(3, 3, CV_8UC1);
  cv::imwrite((root() / "bitmap.bmp").string(), replaced);
  EXPECT_EQ(write_image_pack(root(), pack_file()), 3u);

  const ImagePack pack(pack_file());
  EXPECT_EQ(pack.paths(), (std::vector<std::string>{"bitmap.bmp", "s1/colour.png", "s1/o2/gray.png"}));
  expect_identical(pack.read("bitmap.bmp"), decode_like_training(root() / "bitmap.bmp"), "bitmap.bmp");
}

TEST_F(ImagePackTest, AnUndecodableImageLeavesNoPack) {
  const fs::path corrupt = root() / "s1" / "o2" / "corrupt.png";
  write_file(corrupt, "\x89PNG\r\n\x1a\n but nothing else");
  expect_input_error([&] { write_image_pack(root(), pack_file()); }, corrupt, "cannot decode image");
  EXPECT_EQ(fs::directory_iterator(out_dir()), fs::directory_iterator()) << "neither pack nor temporary file";
}

TEST_F(ImagePackTest, AFailedRewriteKeepsTheOldPack) {
  write_image_pack(root(), pack_file());
  const std::string before = read_file(pack_file());
  write_file(root() / "corrupt.jpg", "not a jpeg");
  EXPECT_THROW(write_image_pack(root(), pack_file()), InputError);
  EXPECT_EQ(read_file(pack_file()), before);
  EXPECT_EQ(std::distance(fs::directory_iterator(out_dir()), fs::directory_iterator()), 1);
}

TEST_F(ImagePackTest, RejectsARootWithoutImages) {
  const fs::path empty = out_dir() / "empty";
  fs::create_directories(empty / "nested");
  write_file(empty / "nested" / "readme.txt", "no images here\n");
  expect_input_error([&] { write_image_pack(empty, pack_file()); }, empty, "no images");
  expect_input_error([&] { write_image_pack(out_dir() / "nowhere", pack_file()); }, out_dir() / "nowhere",
                     "image folder not found");
  EXPECT_FALSE(fs::exists(pack_file()));
}

TEST_F(ImagePackTest, RejectsFilesThatAreNotPacks) {
  const fs::path missing = out_dir() / "missing.h5";
  expect_input_error([&] { ImagePack{missing}; }, missing, "image pack not found");

  const fs::path text = out_dir() / "text.h5";
  write_file(text, "just some text, long enough to look like a file header........\n");
  expect_input_error([&] { ImagePack{text}; }, text, "not a sealed ILE file");

  write_image_pack(root(), pack_file());
  const std::string bytes = read_file(pack_file());
  const fs::path truncated = out_dir() / "truncated.h5";
  write_file(truncated, bytes.substr(0, bytes.size() / 2));
  expect_input_error([&] { ImagePack{truncated}; }, truncated, "damaged or truncated: holds");

  // An HDF5 file that ILE did not write (or an image pack of version 2) has no seal; sealed, it still is no pack.
  const fs::path foreign = out_dir() / "foreign.h5";
  {
    H5::H5File file(foreign.string(), H5F_ACC_TRUNC, hdf5::sealed_creation());
    const hsize_t count = 4;
    const int values[] = {1, 2, 3, 4};
    file.createDataSet("values", H5::PredType::STD_I32LE, H5::DataSpace(1, &count))
        .write(values, H5::PredType::NATIVE_INT);
  }
  fs::copy_file(foreign, out_dir() / "unsealed.h5");
  expect_input_error([&] { ImagePack{out_dir() / "unsealed.h5"}; }, out_dir() / "unsealed.h5",
                     "not a sealed ILE file");
  hdf5::seal_file(foreign);
  expect_input_error([&] { ImagePack{foreign}; }, foreign, "not an ILE image pack");
}

// libhdf5 crashes inside its own parser on some damaged files (tests/fuzz/README.md), so the whole file is
// checked against its seal before libhdf5 reads it: one flipped byte anywhere is a named error.
TEST_F(ImagePackTest, AFlippedByteAnywhereIsRefusedBeforeHdf5ReadsTheFile) {
  write_image_pack(root(), pack_file());
  const std::string pristine = read_file(pack_file());
  EXPECT_EQ(pristine.substr(0, 18), "ile-sealed-hdf5 1\n");
  for (const std::size_t at : {std::size_t{600}, pristine.size() / 2, pristine.size() - 1}) {
    std::string bytes = pristine;
    bytes[at] = static_cast<char>(bytes[at] ^ 0x01);
    write_file(pack_file(), bytes);
    expect_input_error([&] { ImagePack{pack_file()}; }, pack_file(),
                       "damaged: its contents do not match the SHA-256 of its seal");
  }
  for (const std::size_t at : {std::size_t{20}, std::size_t{500}}) {  // inside "sha256"; in the zero padding
    std::string bytes = pristine;
    bytes[at] = static_cast<char>(bytes[at] ^ 0x01);
    write_file(pack_file(), bytes);
    expect_input_error([&] { ImagePack{pack_file()}; }, pack_file(), "damaged seal");
  }
}

// The checks behind the seal, on files changed through HDF5 and sealed again (as a damaged file with a valid
// seal would be).
TEST_F(ImagePackTest, RejectsANewerVersionAndAnOlderOne) {
  write_image_pack(root(), pack_file());
  const auto set_version = [&](int version) {
    {
      H5::H5File file(pack_file().string(), H5F_ACC_RDWR);
      file.openAttribute("version").write(H5::PredType::NATIVE_INT, &version);
    }
    hdf5::seal_file(pack_file());
  };
  set_version(4);
  expect_input_error([&] { ImagePack{pack_file()}; }, pack_file(), "image pack version 4 is newer");
  set_version(2);
  expect_input_error([&] { ImagePack{pack_file()}; }, pack_file(), "image pack version 2 is older");
}

// Found by tests/fuzz: reading a variable-length string attribute follows a heap pointer from the file, which a
// damaged pack aimed at a crash or an endless loop inside HDF5. ILE writes and reads only a fixed-length one.
TEST_F(ImagePackTest, AVariableLengthFormatAttributeIsNotAPack) {
  write_image_pack(root(), pack_file());
  {
    H5::H5File file(pack_file().string(), H5F_ACC_RDWR);
    file.removeAttr("format");
    const H5::StrType variable(H5::PredType::C_S1, H5T_VARIABLE);
    file.createAttribute("format", variable, H5::DataSpace(H5S_SCALAR)).write(variable, std::string("ile-image-pack"));
  }
  hdf5::seal_file(pack_file());
  expect_input_error([&] { ImagePack{pack_file()}; }, pack_file(), "not an ILE image pack");
}

// Found by fuzzing: 'paths' stored with 2-byte values made libhdf5 read past its own buffer.
TEST_F(ImagePackTest, ADatasetOfAnotherValueSizeIsRefusedBeforeItIsRead) {
  write_image_pack(root(), pack_file());
  {
    H5::H5File file(pack_file().string(), H5F_ACC_RDWR);
    const hsize_t length = file.openDataSet("paths").getSpace().getSimpleExtentNpoints();
    file.unlink("paths");
    const std::vector<std::uint16_t> wide(length, 'a');
    file.createDataSet("paths", H5::PredType::NATIVE_UINT16, H5::DataSpace(1, &length))
        .write(wide.data(), H5::PredType::NATIVE_UINT16);
  }
  hdf5::seal_file(pack_file());
  expect_input_error([&] { ImagePack{pack_file()}; }, pack_file(), "paths has 2-byte elements, not 1");
}

// Behind the seal, every dataset carries a Fletcher-32 checksum: a flipped pixel in a sealed file fails the read
// of its image, naming the pack and the image, instead of silently changing what is learned.
TEST_F(ImagePackTest, AFlippedPixelBehindAValidSealFailsTheReadNamingTheImage) {
  write_image_pack(root(), pack_file());
  const ImagePack pristine(pack_file());
  const cv::Mat photo = pristine.read("s2/photo.jpg");
  std::string bytes = read_file(pack_file());
  // The photo's pixels, found in the file by their first 32 bytes.
  const std::string signature(reinterpret_cast<const char*>(photo.data), 32);
  const std::size_t at = bytes.find(signature);
  ASSERT_NE(at, std::string::npos);
  bytes[at + 40] = static_cast<char>(bytes[at + 40] ^ 0x01);
  write_file(pack_file(), bytes);
  hdf5::seal_file(pack_file());
  const ImagePack damaged(pack_file());
  expect_input_error([&] { damaged.read("s2/photo.jpg"); }, pack_file(), "cannot read image s2/photo.jpg");
}

}  // namespace
}  // namespace ile::data
