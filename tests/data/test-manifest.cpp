#include "ile/data/error.h"
#include "ile/data/manifest.h"
#include "ile/data/utf8.h"

#include "ile/data/temp_dir.h"
#include "support.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <sys/stat.h>

#include <filesystem>
#include <functional>
#include <fstream>
#include <random>
#include <string>
#include <vector>

namespace ile::data {
namespace {

namespace fs = std::filesystem;

using ile::TempDir;

using ile::testing::write_file;

// A folder with a few small images next to which each test writes its manifest.csv.
class ManifestTest : public ::testing::Test {
 protected:
  ManifestTest() {
    cv::imwrite(path("gray.png"), cv::Mat(8, 8, CV_8UC1, cv::Scalar(100)));
    cv::imwrite(path("colour.png"), cv::Mat(8, 8, CV_8UC3, cv::Scalar(10, 20, 30)));
    cv::imwrite(path("alpha.png"), cv::Mat(8, 8, CV_8UC4, cv::Scalar(10, 20, 30, 40)));
    write_file(path("notes.txt"), "not an image\n");
  }

  std::string path(const std::string& name) const { return (dir_.path() / name).string(); }

  fs::path write_csv(const std::string& text) const {
    write_file(path("manifest.csv"), text);
    return path("manifest.csv");
  }

 private:
  TempDir dir_;
};

std::vector<std::string> origins(const Batch& batch) {
  std::vector<std::string> result;
  for (const Sample& sample : batch) result.push_back(sample.origin);
  return result;
}

TEST(InputError, FormatsFileAndLine) {
  EXPECT_STREQ(InputError("data/manifest.csv", 12, "empty path").what(), "data/manifest.csv:12: empty path");
  EXPECT_STREQ(InputError("data/manifest.csv", 0, "no test rows").what(), "data/manifest.csv: no test rows");
  const InputError error("a.csv", 3, "bad");
  EXPECT_EQ(error.file(), "a.csv");
  EXPECT_EQ(error.line(), 3u);
}

TEST_F(ManifestTest, OrdersBatchesByNumberAndLabelsByFirstAppearance) {
  const fs::path csv = write_csv(
      "label,path,split,batch,group\n"
      "dog,colour.png,train,3,alice\n"
      "cat,gray.png,train,0,bob\n"
      "dog,alpha.png,train,3,\n"
      "bird,gray.png,test,,alice\n"
      "dog,colour.png,test,7,\n");
  const std::string prefix = csv.string() + ":";
  Stream stream = manifest_stream(csv);

  EXPECT_EQ(stream.label_names, (std::vector<std::string>{"dog", "cat", "bird"}));
  ASSERT_EQ(stream.train_batches.size(), 2u);
  EXPECT_EQ(origins(stream.train_batches[0]), (std::vector<std::string>{prefix + "3"}));
  EXPECT_EQ(origins(stream.train_batches[1]), (std::vector<std::string>{prefix + "2", prefix + "4"}));
  EXPECT_EQ(origins(stream.test), (std::vector<std::string>{prefix + "5", prefix + "6"}));

  const Sample& cat = stream.train_batches[0][0];
  EXPECT_EQ(cat.label, 1);
  EXPECT_EQ(cat.group, 1);
  EXPECT_EQ(cat.path, path("gray.png"));
  EXPECT_TRUE(cat.image.empty()) << "images are decoded lazily";
  EXPECT_EQ(stream.train_batches[1][0].group, 0);
  EXPECT_EQ(stream.train_batches[1][1].group, -1);
  EXPECT_EQ(stream.test[0].label, 2);
  EXPECT_EQ(stream.test[0].group, 0);
  EXPECT_EQ(stream.description, "manifest " + csv.string() + ": 2 batches, 3 train, 2 test, 3 labels");

  EXPECT_EQ(load_image(cat).type(), CV_8UC1);
  load_images(stream.train_batches[1]);
  EXPECT_EQ(stream.train_batches[1][0].image.type(), CV_8UC3);
  const cv::Mat without_alpha = stream.train_batches[1][1].image;
  ASSERT_EQ(without_alpha.type(), CV_8UC3);
  EXPECT_EQ(without_alpha.at<cv::Vec3b>(0, 0), cv::Vec3b(10, 20, 30));
}

TEST_F(ManifestTest, ReadsQuotedFieldsCrlfAndBlankLines) {
  cv::imwrite(path("with, comma.png"), cv::Mat(8, 8, CV_8UC1, cv::Scalar(0)));
  const fs::path csv = write_csv(
      "\xEF\xBB\xBFpath, label, split, batch\r\n"
      "\"with, comma.png\",\"shirt, long\",train,0\r\n"
      "\r\n"
      "gray.png,\"say \"\"hi\"\"\",test,\r\n");
  const Stream stream = manifest_stream(csv);

  EXPECT_EQ(stream.label_names, (std::vector<std::string>{"shirt, long", "say \"hi\""}));
  ASSERT_EQ(stream.train_batches.size(), 1u);
  EXPECT_EQ(stream.train_batches[0][0].path, path("with, comma.png"));
  ASSERT_EQ(stream.test.size(), 1u);
  EXPECT_EQ(stream.test[0].origin, csv.string() + ":4");
}

TEST_F(ManifestTest, ReportsUndecodableImagesWhenLoaded) {
  write_file(path("corrupt.png"), "\x89PNG\r\n\x1a\n but nothing else");
  cv::imwrite(path("deep.png"), cv::Mat(8, 8, CV_16UC1, cv::Scalar(1000)));
  const Stream stream =
      manifest_stream(write_csv("path,label,split,batch\n"
                                "corrupt.png,cat,train,0\n"
                                "deep.png,cat,test,\n"));

  try {
    load_image(stream.train_batches[0][0]);
    FAIL() << "a corrupt PNG decoded";
  } catch (const InputError& error) {
    EXPECT_EQ(error.file(), path("manifest.csv"));
    EXPECT_EQ(error.line(), 2u);
    EXPECT_NE(std::string(error.what()).find("manifest.csv:2: cannot decode image"), std::string::npos);
  }
  try {
    load_image(stream.test[0]);
    FAIL() << "a 16-bit PNG was accepted";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("manifest.csv:3: "), std::string::npos) << error.what();
    EXPECT_NE(std::string(error.what()).find("not 8-bit"), std::string::npos) << error.what();
  }
}

// One pixel over ILE's limit (64 Mpx) is an error naming the image, not an allocation of gigabytes later.
TEST_F(ManifestTest, RefusesAnImageOverThePixelLimit) {
  cv::imwrite(path("huge.png"), cv::Mat(8192, 8193, CV_8UC1, cv::Scalar(0)));
  const Stream stream = manifest_stream(write_csv("path,label,split,batch\nhuge.png,cat,train,0\nhuge.png,cat,test,\n"));
  try {
    load_image(stream.train_batches[0][0]);
    FAIL() << "a 67 Mpx image was accepted";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("manifest.csv:2: image " + path("huge.png") + " has 8193 x 8192 pixels"),
              std::string::npos)
        << error.what();
  }
}

// A FIFO would block the read forever, a missing image would read as "cannot decode".
TEST_F(ManifestTest, RefusesAnImageThatIsMissingOrNotARegularFile) {
  const auto expect_error = [](const std::function<void()>& read, const std::string& fragment) {
    try {
      read();
      ADD_FAILURE() << "read: " << fragment;
    } catch (const InputError& error) {
      EXPECT_NE(std::string(error.what()).find(fragment), std::string::npos) << error.what();
    }
  };
  const auto listed_at = [](const std::string& image, const std::string& origin) {
    Sample sample;
    sample.path = image;
    sample.origin = origin;
    return sample;
  };
  ASSERT_EQ(::mkfifo(path("fifo.png").c_str(), 0600), 0);
  const std::string csv = "path,label,split,batch\nfifo.png,cat,train,0\ngray.png,cat,test,\n";
  expect_error([&] { manifest_stream(write_csv(csv)); }, "manifest.csv:2: not a regular file: " + path("fifo.png"));
  expect_error([&] { load_image(listed_at(path("fifo.png"), "list.txt:3")); },
               "list.txt:3: image " + path("fifo.png") + " is not a regular file");
  expect_error([&] { load_image(listed_at(path("gone.png"), "list.txt:7")); },
               "list.txt:7: image " + path("gone.png") + " not found");
}

TEST(Utf8, AcceptsWellFormedTextAndRefusesEverythingElse) {
  EXPECT_TRUE(ile::data::is_valid_utf8("plain"));
  EXPECT_TRUE(ile::data::is_valid_utf8("T\xC3\xA4sse \xE2\x82\xAC \xF0\x9F\x90\xB1"));  // Tässe € and a cat
  EXPECT_FALSE(ile::data::is_valid_utf8("mug\xff"));
  EXPECT_FALSE(ile::data::is_valid_utf8("\xC3"));                  // cut short
  EXPECT_FALSE(ile::data::is_valid_utf8("\xC0\xAF"));              // overlong "/"
  EXPECT_FALSE(ile::data::is_valid_utf8("\xED\xA0\x80"));          // a surrogate
  EXPECT_FALSE(ile::data::is_valid_utf8("\xF4\x90\x80\x80"));      // above U+10FFFF
}

TEST_F(ManifestTest, ReportsAMissingFile) {
  try {
    manifest_stream(path("manifest.csv"));
    FAIL() << "a missing manifest was accepted";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("manifest.csv: file not found"), std::string::npos)
        << error.what();
  }
}

struct ErrorCase {
  std::string name;
  std::string csv;
  std::string location;  // "manifest.csv:LINE: ", or "manifest.csv: " for the file as a whole
  std::string message;
};

class ManifestErrorTest : public ManifestTest, public ::testing::WithParamInterface<ErrorCase> {};

TEST_P(ManifestErrorTest, PointsAtTheOffendingLine) {
  const ErrorCase& error_case = GetParam();
  try {
    manifest_stream(write_csv(error_case.csv));
    FAIL() << "the manifest was accepted";
  } catch (const InputError& error) {
    const std::string what = error.what();
    EXPECT_NE(what.find(error_case.location + error_case.message), std::string::npos) << what;
  }
}

const std::string kHeader = "path,label,split,batch\n";
const std::string kTrainRow = "gray.png,cat,train,0\n";
const std::string kTestRow = "gray.png,cat,test,\n";

INSTANTIATE_TEST_SUITE_P(
    Manifest, ManifestErrorTest,
    ::testing::Values(
        ErrorCase{"EmptyFile", "", "manifest.csv: ", "empty file"},
        ErrorCase{"OnlyBlankLines", "\n\r\n  \n", "manifest.csv: ", "empty file"},
        ErrorCase{"DuplicateColumn", "path,label,split,batch,label\n",
                  "manifest.csv:1: ", "duplicate column 'label'"},
        ErrorCase{"MissingColumn", "path,label,split\ngray.png,cat,train\n",
                  "manifest.csv:1: ", "missing column 'batch'"},
        ErrorCase{"UnknownColumn", "path,label,split,batch,colour\n",
                  "manifest.csv:1: ", "unknown column 'colour'"},
        ErrorCase{"WrongFieldCount", kHeader + kTrainRow + "gray.png,cat,train\n",
                  "manifest.csv:3: ", "expected 4 fields"},
        ErrorCase{"EmptyPath", kHeader + ",cat,train,0\n", "manifest.csv:2: ", "empty path"},
        ErrorCase{"LabelNotUtf8", kHeader + kTrainRow + "gray.png,x\xff,test,\n", "manifest.csv:3: ",
                  "the label is not valid UTF-8"},
        ErrorCase{"EmptyLabel", kHeader + kTrainRow + "gray.png,,test,\n",
                  "manifest.csv:3: ", "label-free row"},
        ErrorCase{"ReservedLabel", kHeader + kTrainRow + "gray.png,unknown,test,\n",
                  "manifest.csv:3: ", "the label \"unknown\" is reserved"},
        ErrorCase{"InvisibleLabel", kHeader + kTrainRow + "gray.png,\xC2\xA0,test,\n",
                  "manifest.csv:3: ", "the label is empty or only white space or invisible characters"},
        ErrorCase{"UnknownSplit", kHeader + "gray.png,cat,validation,0\n",
                  "manifest.csv:2: ", "split must be train or test, got 'validation'"},
        ErrorCase{"NegativeBatch", kHeader + "gray.png,cat,train,-1\n",
                  "manifest.csv:2: ", "batch must be a non-negative integer, got '-1'"},
        ErrorCase{"FractionalBatch", kHeader + "gray.png,cat,train,1.5\n",
                  "manifest.csv:2: ", "batch must be a non-negative integer"},
        ErrorCase{"EmptyTrainBatch", kHeader + "gray.png,cat,train,\n",
                  "manifest.csv:2: ", "batch must be a non-negative integer"},
        ErrorCase{"MissingImage", kHeader + "nowhere.png,cat,train,0\n",
                  "manifest.csv:2: ", "image not found"},
        ErrorCase{"UnknownImageFormat", kHeader + "notes.txt,cat,train,0\n",
                  "manifest.csv:2: ", "unknown image format"},
        ErrorCase{"NoTrainRows", kHeader + kTestRow, "manifest.csv: ", "no train rows"},
        ErrorCase{"NoTestRows", kHeader + kTrainRow, "manifest.csv: ", "no test rows"},
        ErrorCase{"UnterminatedQuote", kHeader + "\"gray.png,cat,train,0\n",
                  "manifest.csv:2: ", "unterminated quoted field"},
        ErrorCase{"TextAfterClosingQuote", kHeader + "\"gray\".png,cat,train,0\n",
                  "manifest.csv:2: ", "unexpected text after a closing quote"},
        ErrorCase{"QuoteInsideUnquotedField", kHeader + "gr\"ay.png,cat,train,0\n",
                  "manifest.csv:2: ", "quote inside an unquoted field"},
        ErrorCase{"LinesCountedAcrossBlankCrlfLines",
                  "path,label,split,batch\r\n\r\ngray.png,cat,train,0\r\n\r\ngray.png,cat,test,,extra\r\n",
                  "manifest.csv:5: ", "expected 4 fields"},
        ErrorCase{"LinesCountedInsideQuotes",
                  "path,label,split,batch,group\ngray.png,cat,train,0,\"two\nlines\"\ngray.png,cat,exam,,u\n",
                  "manifest.csv:4: ", "split must be train or test"}),
    [](const ::testing::TestParamInfo<ErrorCase>& info) { return info.param.name; });

}  // namespace
}  // namespace ile::data
