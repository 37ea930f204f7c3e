#include "ile/io/atomic_file.h"
#include "ile/io/results.h"

#include <gtest/gtest.h>

#include <opencv2/core.hpp>

#include <fstream>
#include <sstream>

using namespace ile;

namespace {

class TempDir : public ::testing::Test {
 protected:
  void SetUp() override {
    dir = std::filesystem::temp_directory_path() /
          ("ile-test-results-" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "-" +
           ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
  }
  void TearDown() override { std::filesystem::remove_all(dir); }
  std::filesystem::path dir;
};

std::string read(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

eval::RunRecord two_steps() {
  eval::RunRecord record;
  for (int i = 0; i < 2; ++i) {
    eval::StepRecord step;
    step.step = i;
    step.seen_samples = 10 * (i + 1);
    step.seen_labels = 2 * (i + 1);
    step.clusters = 5 * (i + 1);
    step.stored_bytes = 1000 * (i + 1);
    step.evaluation.accuracy = 0.5 + 0.25 * i;
    step.train.describe = 1.0;
    step.evaluation.predict_seconds = 0.5;
    record.steps.push_back(step);
  }
  record.seconds = 4;
  return record;
}

}  // namespace

using AtomicFile = TempDir;
using Results = TempDir;

TEST_F(AtomicFile, WritesAndReplacesWithoutLeavingTemporaries) {
  io::write_file_atomically(dir / "a.txt", "first");
  io::write_file_atomically(dir / "a.txt", "second");
  EXPECT_EQ(read(dir / "a.txt"), "second");
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir), {}), 1);
}

TEST_F(AtomicFile, AFailureNamesThePath) {
  try {
    io::write_file_atomically(dir / "missing" / "a.txt", "x");
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find((dir / "missing").string()), std::string::npos) << e.what();
  }
}

TEST_F(Results, JsonHoldsConfigStepsAndFinal) {
  const nlohmann::json json = io::results_json(two_steps(), {{"config", {{"memory", {{"cap", 3}}}}}, {"stream", "tiny stream"}});
  EXPECT_EQ(json["config"]["memory"]["cap"], 3);
  EXPECT_EQ(json["stream"], "tiny stream");
  ASSERT_EQ(json["steps"].size(), 2u);
  EXPECT_EQ(json["steps"][1]["seen_labels"], 4);
  EXPECT_EQ(json["steps"][1]["stored_bytes"], 2000);
  EXPECT_DOUBLE_EQ(json["steps"][0]["seconds"]["describe"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(json["final"]["accuracy"].get<double>(), 0.75);
  EXPECT_DOUBLE_EQ(json["final"]["train_seconds"].get<double>(), 2.0);
  EXPECT_DOUBLE_EQ(json["final"]["test_seconds"].get<double>(), 1.0);
  EXPECT_EQ(json["final"]["clusters"], 10);
}

TEST_F(Results, CsvHasAHeaderAndOneRowPerStep) {
  std::istringstream csv(io::steps_csv(two_steps()));
  std::string header, row;
  std::getline(csv, header);
  EXPECT_EQ(header.rfind("step,seen_samples,seen_labels,accuracy,clusters,stored_bytes,", 0), 0u);
  int rows = 0;
  while (std::getline(csv, row)) ++rows;
  EXPECT_EQ(rows, 2);
}

TEST_F(Results, WritesAllThreeFilesAndAReadablePicture) {
  io::write_run_outputs(dir, two_steps(), nlohmann::json::object(), "tiny stream");
  EXPECT_TRUE(std::filesystem::exists(dir / "steps.csv"));
  const nlohmann::json json = nlohmann::json::parse(read(dir / "results.json"));
  EXPECT_EQ(json["steps"].size(), 2u);
  const cv::Mat chart = io::accuracy_chart(two_steps(), "tiny");
  EXPECT_GT(chart.rows, 400);
  EXPECT_GT(cv::countNonZero(chart.reshape(1) < 128), 1000) << "the chart draws axes, text and lines";
  EXPECT_GT(std::filesystem::file_size(dir / "accuracy.png"), 1000u);
}
