#include "ile/data/temp_dir.h"
#include "ile/io/atomic_file.h"
#include "ile/io/report.h"
#include "ile/io/results.h"

#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <fstream>
#include <sstream>
#include <utility>
#include <vector>

using namespace ile;

namespace {

class ScratchFolder : public ::testing::Test {
 protected:
  ile::TempDir scratch_{"ile-test-results"};
  const std::filesystem::path& dir = scratch_.path();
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

// Two steps over labels "cat" (taught by batch 1) and "dog, big" (batch 2), two test views each:
// R = {{1}, {0.5, 1}}, so forgetting 0.5 and BWT -0.5; the last confusion has cat -> dog once.
eval::RunRecord scored_steps() {
  eval::RunRecord record = two_steps();
  record.label_names = {"cat", "dog, big"};
  record.experience_of_label = {0, 1};
  record.steps[0].evaluation.scores.per_experience = {{2, 2}};
  record.steps[0].evaluation.scores.per_label = {{2, 2}, {0, 2}};
  record.steps[0].evaluation.scores.seen = {2, 2};
  record.steps[1].evaluation.scores.per_experience = {{1, 2}, {2, 2}};
  record.steps[1].evaluation.scores.per_label = {{1, 2}, {2, 2}};
  record.steps[1].evaluation.scores.seen = {3, 4};
  record.confusion = eval::ConfusionMatrix(2);
  for (const auto& [truth, predicted] : std::vector<std::pair<int, int>>{{0, 0}, {0, 1}, {1, 1}, {1, 1}})
    record.confusion.add(truth, predicted);
  return record;
}

}  // namespace

using AtomicFile = ScratchFolder;
using Results = ScratchFolder;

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

TEST_F(Results, JsonHoldsTheContinualLearningFigures) {
  const nlohmann::json json = io::results_json(scored_steps(), nlohmann::json::object());
  const nlohmann::json& step2 = json["steps"][1];
  ASSERT_EQ(step2["per_experience"].size(), 2u);
  EXPECT_EQ(step2["per_experience"][0]["experience"], 1);
  EXPECT_DOUBLE_EQ(step2["per_experience"][0]["accuracy"].get<double>(), 0.5);
  EXPECT_EQ(step2["per_label"][1]["label"], "dog, big");
  EXPECT_DOUBLE_EQ(step2["seen_accuracy"].get<double>(), 0.75);
  const nlohmann::json& final_result = json["final"];
  EXPECT_DOUBLE_EQ(final_result["average_accuracy"].get<double>(), 0.75);
  EXPECT_DOUBLE_EQ(final_result["forgetting"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(final_result["bwt"].get<double>(), -0.5);
  EXPECT_EQ(final_result["experiences"][1]["labels"][0], "dog, big");
  EXPECT_EQ(final_result["confusion"]["columns"].back(), "unknown");
  EXPECT_EQ(final_result["confusion"]["counts"][0], (nlohmann::json{1, 1, 0}));
  EXPECT_EQ(final_result["per_label"][0]["correct"], 1);
}

TEST_F(Results, AOneStepRunHasNullForgettingAndBwt) {
  eval::RunRecord record = scored_steps();
  record.steps.pop_back();
  const nlohmann::json json = io::results_json(record, nlohmann::json::object());
  EXPECT_TRUE(json["final"]["forgetting"].is_null());
  EXPECT_TRUE(json["final"]["bwt"].is_null());
  EXPECT_DOUBLE_EQ(json["final"]["average_accuracy"].get<double>(), 1.0);
}

TEST_F(Results, WritesTheAccuracyMatrixConfusionAndPerClassFiles) {
  io::write_run_outputs(dir, scored_steps(), nlohmann::json::object(), "tiny stream");
  EXPECT_EQ(read(dir / "accuracy_matrix.csv"), "step,experience_1,experience_2\n0,1,\n1,0.5,1\n");
  EXPECT_EQ(read(dir / "confusion.csv"), "true \\ predicted,cat,\"dog, big\",unknown\ncat,1,1,0\n\"dog, big\",0,2,0\n");
  for (const char* png : {"accuracy_matrix.png", "confusion.png", "per_class.png"}) {
    const cv::Mat image = cv::imread((dir / png).string());
    ASSERT_FALSE(image.empty()) << png;
    EXPECT_GT(cv::countNonZero(image.reshape(1) < 128), 200) << png << " draws cells, names and text";
  }
}

namespace {

// A results.json of two steps whose accuracies are `first` and `last`, with forgetting `forgetting`, under a
// config whose memory.cap is `cap` and whose seeds are all `seed`.
nlohmann::json seeded_results(double first, double last, double forgetting, int cap, int seed) {
  eval::RunRecord record = two_steps();
  record.steps[0].evaluation.accuracy = first;
  record.steps[1].evaluation.accuracy = last;
  nlohmann::json results = io::results_json(
      record, {{"config",
                {{"memory", {{"cap", cap}}},
                 {"run", {{"seed", seed}, {"threads", 2}}},
                 {"train", {{"seed", seed}}},
                 {"data", {{"seed", seed}}},
                 {"output", {{"dir", "runs/x/seed-" + std::to_string(seed)}}}}},
               {"memory", {{"stored_mb", 0.002}, {"network_mb", 14.0}, {"peak_rss_mb", 300.0 + seed}}}});
  results["final"]["forgetting"] = forgetting;
  return results;
}

std::vector<std::string> csv_rows(const std::string& csv) {
  std::istringstream in(csv);
  std::vector<std::string> rows;
  for (std::string row; std::getline(in, row);) rows.push_back(row);
  return rows;
}

}  // namespace

TEST(Report, ARunSummaryIsReadFromResultsJson) {
  const io::RunSummary summary = io::run_summary(seeded_results(0.5, 0.75, 0.1, 3, 0));
  EXPECT_EQ(summary.step_accuracy, (std::vector<double>{0.5, 0.75}));
  EXPECT_DOUBLE_EQ(summary.accuracy(), 0.75);
  EXPECT_EQ(summary.step_seconds, (std::vector<double>{1.5, 1.5}));
  EXPECT_DOUBLE_EQ(summary.train_seconds, 2.0);
  EXPECT_DOUBLE_EQ(summary.test_seconds, 1.0);
  EXPECT_DOUBLE_EQ(*summary.forgetting, 0.1);
  EXPECT_FALSE(summary.bwt.has_value());  // the record has no per-experience scores
  EXPECT_DOUBLE_EQ(summary.peak_rss_mb, 300.0);
  nlohmann::json broken = seeded_results(0.5, 0.75, 0.1, 3, 0);
  broken["steps"][1].erase("accuracy");
  try {
    io::run_summary(broken);
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("steps[].accuracy"), std::string::npos) << e.what();
  }
  // Numbers no run can produce are refused too (issue 30): an accuracy outside [0, 1], no steps at all.
  const auto refused = [](nlohmann::json results, const std::string& fragment) {
    try {
      io::run_summary(results);
      ADD_FAILURE() << "accepted " << results.dump();
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  for (const double accuracy : {-5.0, 1e300}) {
    nlohmann::json results = seeded_results(0.5, 0.75, 0.1, 3, 0);
    results["steps"][0]["accuracy"] = accuracy;
    refused(results, "steps[].accuracy is " + nlohmann::json(accuracy).dump() + ", outside [0.0, 1.0]");
  }
  nlohmann::json empty = seeded_results(0.5, 0.75, 0.1, 3, 0);
  empty["steps"] = nlohmann::json::array();
  refused(empty, "steps is not an array of steps");
  nlohmann::json negative = seeded_results(0.5, 0.75, 0.1, 3, 0);
  negative["memory"]["stored_mb"] = -1;
  refused(negative, "memory.stored_mb is -1");
}

// Seeds 0 and 1 of cap 3 end at 0.6 and 0.8: mean 0.7, sample std sqrt(0.02) = 0.141421...; forgetting 0.1 and
// 0.3: mean 0.2, std 0.141421... A run of cap 4 is another experiment (which the experiment stage's key list
// decides; here: the cap alone): a row of its own.
TEST(Report, RunsOfOneExperimentShareARowWithTheirStd) {
  nlohmann::json other_stream = seeded_results(0.5, 0.6, 0.1, 3, 2);
  other_stream["stream"] = "another fold";
  const auto same_cap = [](const nlohmann::json& a, const nlohmann::json& b) { return a["memory"] == b["memory"]; };
  const std::vector<io::ComparedRun> rows = io::group_by_config({{"runs/x/seed-0", seeded_results(0.5, 0.6, 0.1, 3, 0)},
                                                                 {"runs/y", seeded_results(0.5, 0.9, 0.0, 4, 0)},
                                                                 {"runs/x/seed-1", seeded_results(0.7, 0.8, 0.3, 3, 1)},
                                                                 {"runs/z", other_stream}},
                                                                same_cap);
  ASSERT_EQ(rows.size(), 3u);
  EXPECT_EQ(rows[2].name, "runs/z");  // the same config on another stream (an MHRI fold, say)
  EXPECT_EQ(rows[0].name, "runs/x");
  EXPECT_EQ(rows[0].seeds.size(), 2u);
  EXPECT_EQ(rows[1].name, "runs/y");
  const std::vector<std::string> csv = csv_rows(io::comparison_csv(rows));
  ASSERT_EQ(csv.size(), 4u);
  EXPECT_EQ(csv[0], "variant,runs,accuracy,std,forgetting,forgetting_std,bwt,bwt_std,train_seconds,test_seconds,"
                    "stored_mb,network_mb,peak_rss_mb");
  EXPECT_EQ(csv[1], "runs/x,2,0.7,0.141421,0.2,0.141421,,,2,1,0.002,14,300.5");
  EXPECT_EQ(csv[2], "runs/y,1,0.9,,0,,,,2,1,0.002,14,300");
  const std::string table = io::comparison_markdown(rows, "t");
  EXPECT_NE(table.find("| runs/x | 2 | 70.00 | 14.14 | 20.00 ± 14.14 | – |"), std::string::npos) << table;
  EXPECT_NE(table.find("| runs/y | 1 | 90.00 | – | 0.00 | – |"), std::string::npos) << table;
  const cv::Mat chart = io::accuracy_comparison_chart(rows, "t");
  EXPECT_FALSE(chart.empty());
}
