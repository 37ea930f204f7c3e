// End to end: a run's checkpoint exported as a bundle predicts what the learner predicts at that checkpoint;
// teaching a new label makes the bundle recognise it; bad bundles fail clearly; ile classify/teach/bench classify.
#include "cli/ile_command.h"
#include "ile/data/fashion_mnist.h"
#include "ile/io/bundle.h"
#include "ile/io/checkpoint.h"
#include "ile/io/recognizer.h"
#include "temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include <fstream>
#include <set>

namespace {

namespace fs = std::filesystem;
using ile::testing::run_ile;
using ile::testing::TempDir;

const std::string kData = " --data.train_per_class 20 --data.test_per_class 10 --data.classes_per_batch 5";

// The learner of `checkpoint`, rebuilt from its config and restored, predicting `images`.
std::vector<ile::memory::Prediction> learner_predictions(const fs::path& checkpoint, const std::vector<cv::Mat>& images) {
  const ile::io::Checkpoint c = ile::io::read_checkpoint(checkpoint);
  const auto descriptor = ile::descriptors::make_descriptor(ile::io::descriptor_config_from(c.config));
  ile::learner::Learner learner(*descriptor, ile::io::memory_config_from(c.config, c.variant));
  ile::io::restore_checkpoint(c, learner, nullptr);
  return learner.predict(descriptor->describe(images));
}

std::vector<cv::Mat> test_images() {
  ile::data::FashionMnistConfig config;
  config.train_per_class = 20;
  config.test_per_class = 10;
  config.classes_per_batch = 5;
  std::vector<cv::Mat> images;
  for (const ile::data::Sample& sample : ile::data::fashion_mnist_stream(config).test) images.push_back(sample.image);
  return images;
}

// `diverse`: the embedding must tell the test images apart, so that equal predictions mean something. (A tiny
// finetuned MobileNetV2 at 32 px collapses its embedding, so that check is for unfinetuned runs.)
void expect_same_predictions(const fs::path& checkpoint, const fs::path& bundle, bool diverse) {
  const std::vector<cv::Mat> images = test_images();
  const std::vector<ile::memory::Prediction> expected = learner_predictions(checkpoint, images);
  ile::Recognizer recognizer = ile::Recognizer::open(bundle);
  const std::vector<ile::Recognition> got = recognizer.classify(images);
  ASSERT_EQ(got.size(), expected.size());
  std::set<float> distances;
  for (std::size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].label_id, expected[i].label) << "image " << i;
    EXPECT_NEAR(got[i].distance, expected[i].distance, 1e-4) << "image " << i;
    EXPECT_FLOAT_EQ(got[i].confidence, expected[i].confidence) << "image " << i;
    distances.insert(expected[i].distance);
  }
  if (diverse) EXPECT_GT(distances.size(), images.size() / 2) << "degenerate embedding: the comparison proves little";
}

class Bundle : public ::testing::Test {
 protected:
  fs::path run(const std::string& options) {
    const fs::path out = dir_.path() / "run";
    const auto command = run_ile("run" + kData + options + " --output.dir " + out.string());
    EXPECT_EQ(command.status, 0) << command.output;
    return out / "checkpoints" / "step-000002.h5";
  }
  fs::path export_bundle(const fs::path& checkpoint) {
    const fs::path bundle = dir_.path() / "bundle";
    const auto command = run_ile("export --checkpoint " + checkpoint.string() + " --out " + bundle.string());
    EXPECT_EQ(command.status, 0) << command.output;
    return bundle;
  }
  TempDir dir_{"ile-test-bundle"};
};

TEST_F(Bundle, ACnnBundlePredictsLikeTheLearner) {
  const fs::path checkpoint = run(
      " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+d --memory.cap 8"
      " --memory.metric cosine");
  const fs::path bundle = export_bundle(checkpoint);
  EXPECT_TRUE(fs::exists(bundle / "encoder.pt"));
  expect_same_predictions(checkpoint, bundle, true);

  std::ifstream manifest(bundle / "manifest.json");
  const nlohmann::json m = nlohmann::json::parse(manifest);
  EXPECT_EQ(m["memory"]["cap"], 8);
  EXPECT_EQ(m["memory"]["metric"], "cosine");
  EXPECT_EQ(m["descriptor"]["encoder"]["input_size"], 32);
}

TEST_F(Bundle, ACnnBundleCarriesTheFinetunedWeightsAndGrownHead) {
  const fs::path checkpoint = run(
      " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+d+r --memory.cap 4"
      " --train.head_epochs 1 --train.all_epochs 1");
  expect_same_predictions(checkpoint, export_bundle(checkpoint), false);
}

TEST_F(Bundle, AStaticDescriptorBundleHasNoTorchScriptAndLearnsNewLabels) {
  const fs::path checkpoint = run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc+d --memory.cap 5");
  const fs::path bundle = export_bundle(checkpoint);
  EXPECT_FALSE(fs::exists(bundle / "encoder.pt"));
  expect_same_predictions(checkpoint, bundle, true);

  // A pattern unlike any garment, taught under a new label, is then recognised; the taught bundle persists.
  cv::Mat checker(28, 28, CV_8UC1);
  for (int y = 0; y < 28; ++y)
    for (int x = 0; x < 28; ++x) checker.at<uchar>(y, x) = ((x / 4 + y / 4) % 2) ? 255 : 0;
  const fs::path image = dir_.path() / "checker.png";
  cv::imwrite(image.string(), checker);
  std::string five;
  for (int i = 0; i < 5; ++i) five += " " + image.string();
  const auto taught = run_ile("teach --bundle " + bundle.string() + " --label checkerboard" + five);
  ASSERT_EQ(taught.status, 0) << taught.output;
  const auto classified = run_ile("classify --bundle " + bundle.string() + " " + image.string());
  ASSERT_EQ(classified.status, 0) << classified.output;
  EXPECT_NE(classified.output.find(image.string() + " checkerboard 1.000"), std::string::npos) << classified.output;
  ile::Recognizer reopened = ile::Recognizer::open(bundle);
  EXPECT_EQ(reopened.labels().back(), "checkerboard");
  EXPECT_EQ(reopened.classify(checker).label, "checkerboard");

  const auto bench = run_ile("bench classify --bundle " + bundle.string() + " --repeats 20 " + image.string());
  ASSERT_EQ(bench.status, 0) << bench.output;
  EXPECT_NE(bench.output.find("| p50 ms | p99 ms | images/s |"), std::string::npos) << bench.output;
}

TEST_F(Bundle, MissingFilesAndOtherVersionsFailClearly) {
  const fs::path bundle = export_bundle(run(" --descriptor.kind raw --descriptor.size 16 --learner.variant inc"));
  const auto expect_open_error = [&](const std::string& fragment) {
    try {
      ile::Recognizer::open(bundle);
      ADD_FAILURE() << "opened";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  std::ifstream in(bundle / "manifest.json");
  nlohmann::json manifest = nlohmann::json::parse(in);
  manifest["version"] = 99;
  std::ofstream(bundle / "manifest.json") << manifest.dump();
  expect_open_error("bundle format version 99");
  manifest["version"] = ile::io::kBundleVersion;
  std::ofstream(bundle / "manifest.json") << manifest.dump();
  fs::remove(bundle / "memory.h5");
  expect_open_error("memory.h5: missing from the bundle");
  fs::remove(bundle / "manifest.json");
  expect_open_error("manifest.json: not found");
  const auto command = run_ile("classify --bundle " + bundle.string() + " x.png");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("manifest.json: not found"), std::string::npos) << command.output;
}

}  // namespace
