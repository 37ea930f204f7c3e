// End to end: `ile bench step` (one inc+d+r update timed per stage, against scripts/reference_step.py) and
// `ile bench project-core50` (per-view costs on the official NICv2-79 memory trajectory), at tiny sizes.
#include "cli/ile_command.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;
using ile::testing::Command;
using ile::testing::read_json;
using ile::testing::run_ile;
using ile::TempDir;

const char* const kTinyStep =
    "bench step --views 40 --batch-views 10 --test 20 --size 32 --image-size 32 --epochs-all 1 --epochs-head 1 "
    "--threads 2";

const std::vector<std::string> kStageNames = {
    "describe the new batch (decode + embed)", "insert into the memory (merges)",
    "stored views to one input tensor",        "phase 1: frozen backbone features, once",
    "phase 1: head epochs on cached features", "phase 2: all layers",
    "re-embed the stored views",               "evaluation: describe the test views",
    "evaluation: k-NN of the test views"};

// The table row of `stage`, split at '|'.
std::vector<std::string> row_of(const std::string& output, const std::string& stage) {
  const auto at = output.find("| " + stage + " |");
  if (at == std::string::npos) return {};
  const std::string line = output.substr(at, output.find('\n', at) - at);
  std::vector<std::string> cells;
  std::stringstream in(line);
  std::string cell;
  while (std::getline(in, cell, '|')) cells.push_back(cell);
  return cells;  // cells[0] is empty (before the first '|'), cells[1] the stage
}

TEST(BenchStep, TimesEveryStageAgainstPyTorch) {
  TempDir dir("ile-test-bench-step");
  const fs::path out = dir.path() / "step.json";
  const Command command = run_ile(std::string(kTinyStep) + " --compare true --out " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  for (const std::string& stage : kStageNames) {
    const std::vector<std::string> cells = row_of(command.output, stage);
    ASSERT_EQ(cells.size(), 8u) << stage << "\n" << command.output;
    EXPECT_GT(std::stod(cells[2]), 0) << stage;  // images
    EXPECT_GT(std::stod(cells[3]), 0) << stage;  // ile seconds
    EXPECT_GT(std::stod(cells[5]), 0) << stage;  // PyTorch seconds
  }
  EXPECT_NE(command.output.find("**whole update**"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("TorchScript optimize_for_inference"), std::string::npos);
  EXPECT_EQ(command.output.find("target"), std::string::npos) << "goals are the README's\n" << command.output;

  const nlohmann::json result = read_json(out);
  EXPECT_EQ(result["config"]["views"], 40);
  for (const char* stage : {"describe", "phase2", "reembed", "test_describe"}) {
    EXPECT_GT(result["ile"][stage].get<double>(), 0) << stage;
    EXPECT_GT(result["pytorch"][stage].get<double>(), 0) << stage;
  }
  EXPECT_EQ(result["pytorch_runs"][0]["stored_views"], 40);  // the Python side trained on the same memory
  EXPECT_DOUBLE_EQ(result["ratios"]["phase2_speed"].get<double>(),
                   result["pytorch"]["phase2"].get<double>() / result["ile"]["phase2"].get<double>());
  EXPECT_DOUBLE_EQ(result["ratios"]["update_time"].get<double>(),
                   result["ile_total"].get<double>() / result["pytorch_total"].get<double>());
  EXPECT_GT(result["costs"]["phase2_per_stored_epoch"].get<double>(), 0);
  EXPECT_GT(result["costs"]["reembed_per_stored"].get<double>(), 0);
}

TEST(BenchStep, RejectsAMemoryTooSmallForTheBatch) {
  const Command command = run_ile("bench step --views 10 --batch-views 10 --size 32 --image-size 32");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("--views"), std::string::npos) << command.output;
}

// The official NICv2-79 run-0 lists: 79 batches, 119,894 training lines, 50 labels, 44,972 test lines. Batch 0
// holds 10 objects with about 300 views each, so S = 120 stores 10 x 120 = 1,200 views after it; by the end
// every one of the 50 labels has more than 120 views: 50 x 120 = 6,000. Summed over the 79 steps, 304,080
// stored views, times 25 epochs = 7,602,000 phase-2 image passes (the issue's 7.6 M).
TEST(ProjectCore50, OfficialNicV2TrajectoryWithAMeasurementMadeNow) {
  const char* metadata = std::getenv("ILE_CORE50_METADATA");
  ASSERT_NE(metadata, nullptr);
  TempDir dir("ile-test-project");
  const fs::path out = dir.path() / "projection.json";
  const Command command = run_ile(
      "bench project-core50 --filelists " + std::string(metadata) +
      " --scenario nicv2_79 --run 0 --size 32 --image-size 32 --measure-views 40 --measure-batch-views 10"
      " --measure-test 20 --measure-epochs-all 1 --measure-epochs-head 1 --threads 2 --out " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("79 batches, 119894 training views, 44972 test views (2249 in the every-20th subset)"),
            std::string::npos)
      << command.output;
  EXPECT_NE(command.output.find("stored views after batch 1: 1200, after batch 79: 6000, max 6000; summed over "
                                "steps 304080; phase 2 image passes 7602000"),
            std::string::npos)
      << command.output;
  EXPECT_NE(command.output.find("**whole run**"), std::string::npos);
  EXPECT_NE(command.output.find("thesis (GPU, CORe50 inc+d+r MobileNet): 38591 s"), std::string::npos);
  const nlohmann::json projection = read_json(out);
  ASSERT_EQ(projection["stored"].size(), 79u);
  EXPECT_EQ(projection["stored"][0], 1200);
  EXPECT_EQ(projection["stored"][78], 6000);
  EXPECT_GT(projection["total_seconds"].get<double>(), 0);
  for (const char* stage : {"describe", "phase2", "reembed", "test_describe"})
    EXPECT_GT(projection["projected_seconds"][stage].get<double>(), 0) << stage;
}

// A real (tiny) inc+d+r run on synthetic data, and its projection from a bench step's costs, stage by stage.
TEST(ProjectCore50, AgainstARealRunFromCostsOfABenchStep) {
  TempDir dir("ile-test-project-against");
  const fs::path root = dir.path() / "synth";
  const Command synth = run_ile("data synth-core50 --out " + root.string() +
                                " --objects 10 --sessions 4 --frames 3 --size 32 --batches 4");
  ASSERT_EQ(synth.status, 0) << synth.output;
  const fs::path run = dir.path() / "run";
  const Command learned = run_ile(
      "bench core50 --root " + root.string() + " --filelists " + (root / "batches_filelists").string() +
      " --scenario nicv2_4 --run 0 --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+d+r"
      " --memory.cap 4 --train.all_epochs 1 --train.head_epochs 1 --run.threads 2 --output.dir " + run.string());
  ASSERT_EQ(learned.status, 0) << learned.output;
  const fs::path costs = dir.path() / "costs.json";
  const Command step = run_ile(std::string(kTinyStep) + " --cap 4 --in-memory true --out " + costs.string());
  ASSERT_EQ(step.status, 0) << step.output;
  for (const std::string& stage : kStageNames) {  // without --compare: stage | seconds | images | img/s
    const std::vector<std::string> cells = row_of(step.output, stage);
    ASSERT_EQ(cells.size(), 5u) << stage << "\n" << step.output;
    EXPECT_GT(std::stod(cells[2]), 0) << stage;
  }
  EXPECT_EQ(step.output.find("PyTorch eager"), std::string::npos);
  const Command command =
      run_ile("bench project-core50 --filelists " + (root / "batches_filelists").string() +
              " --scenario nicv2_4 --run 0 --costs " + costs.string() + " --against " + (run / "results.json").string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("S = 4, 1 + 1 epochs"), std::string::npos) << command.output;  // the run's settings
  for (const char* stage : {"describe", "insert", "update", "reembed", "test_describe", "test_predict"})
    EXPECT_FALSE(row_of(command.output, stage).empty()) << stage << "\n" << command.output;
  EXPECT_NE(command.output.find("projection error on the whole:"), std::string::npos) << command.output;
}

// Costs and runs read from files that are not what they should be: each error names the file and the field.
TEST(ProjectCore50, RefusesCostsAndRunsThatAreNotWhatTheyShouldBe) {
  const char* metadata = std::getenv("ILE_CORE50_METADATA");
  ASSERT_NE(metadata, nullptr);
  TempDir dir("ile-test-project-bad");
  const std::string project = "bench project-core50 --filelists " + std::string(metadata) + " --scenario nicv2_79";
  const struct {
    std::string flag;
    std::string json;
    std::string message;
  } cases[] = {
      {"--costs", "no json", "not JSON (byte "},
      {"--costs", R"({"costs": {"describe_per_view": "fast"}})", "costs.describe_per_view must be a non-negative"},
      {"--costs", "[1, 2, 3]", "not the JSON of `ile bench step` (no \"costs\" object)"},
      {"--against", R"({"config": {"train": {"all_epochs": "many"}}})", "train.all_epochs: \"many\" is not a number"},
      {"--against", R"({"config": {"memory": {"cap": -5}}})", "memory.cap: -5 is out of range"},
      {"--against", R"({"config": 5})", "not the results.json of an ile run"},
  };
  int n = 0;
  for (const auto& c : cases) {
    const fs::path file = dir.path() / ("bad-" + std::to_string(n++) + ".json");
    std::ofstream(file) << c.json;
    const Command command = run_ile(project + " " + c.flag + " " + file.string());
    EXPECT_NE(command.status, 0) << c.json;
    EXPECT_NE(command.output.find(file.string() + ": "), std::string::npos) << command.output;
    EXPECT_NE(command.output.find(c.message), std::string::npos) << command.output;
  }
  const Command folder = run_ile(project + " --costs " + dir.path().string());
  EXPECT_NE(folder.output.find(dir.path().string() + ": not a regular file"), std::string::npos) << folder.output;
}

}  // namespace
