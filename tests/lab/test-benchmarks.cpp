// End to end: the dataset commands (`ile data ...`, `ile bench core50|mhri|data`) on generated trees, and the
// JSON of `ile bench knn` and `ile bench encoder`.
#include "cli/ile_command.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <string>

namespace {

namespace fs = std::filesystem;
using ile::testing::Command;
using ile::testing::make_synthetic_core50;
using ile::testing::read_json;
using ile::testing::read_text;
using ile::testing::run_ile;
using ile::TempDir;

std::vector<double> step_accuracies(const nlohmann::json& results) {
  std::vector<double> accuracies;
  for (const nlohmann::json& step : results["steps"]) accuracies.push_back(step["accuracy"].get<double>());
  return accuracies;
}

TEST(DataDescribe, TablesTheOfficialNicV2Lists) {
  const char* metadata = std::getenv("ILE_CORE50_METADATA");
  ASSERT_NE(metadata, nullptr);
  const Command command =
      run_ile("data describe --filelists " + std::string(metadata) + " --scenario nicv2_79 --run 0");
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("| 0 | 2999 | 1 | 0* 5* 10* 15* 20* 25* 30* 35* 40* 45* | 10 |"), std::string::npos)
      << command.output.substr(0, 600);
  EXPECT_NE(command.output.find("79 training batches, 119894 training lines, 50 labels."), std::string::npos);
  EXPECT_NE(command.output.find("44972 lines, sessions 3 7 10"), std::string::npos);
}

// A synthetic CORe50-shaped tree of two runs (make_synthetic_core50).
class SyntheticCore50 : public ::testing::Test {
 protected:
  void SetUp() override {
    const Command synth = make_synthetic_core50(root(), true);
    ASSERT_EQ(synth.status, 0) << synth.output;
    ASSERT_NE(synth.output.find("SYNTHETIC"), std::string::npos) << synth.output;
  }
  fs::path root() const { return dir_.path() / "synth"; }
  std::string core50_arguments() const {
    return "bench core50 --root " + root().string() + " --filelists " + (root() / "batches_filelists").string() +
           " --scenario nicv2_4 --run 0 --descriptor.kind hc_rgb --memory.cap 4 --learner.variant inc+d";
  }

  TempDir dir_{"ile-test-benchmarks"};
};

TEST_F(SyntheticCore50, DescribePackAndBenchCore50WithTheSameResultsFromFilesAndPack) {
  const Command describe =
      run_ile("data describe --filelists " + (root() / "batches_filelists").string() + " --scenario nicv2_4 --root " +
              root().string());
  ASSERT_EQ(describe.status, 0) << describe.output;
  EXPECT_NE(describe.output.find("4 training batches, 90 training lines, 10 labels."), std::string::npos)
      << describe.output;
  EXPECT_NE(describe.output.find("30 lines, sessions 3, 10 labels, 0 missing images."), std::string::npos)
      << describe.output;
  const fs::path names = root() / "core50_class_names.txt";
  const Command not_a_root = run_ile("data describe --filelists " + (root() / "batches_filelists").string() +
                                     " --scenario nicv2_4 --root " + names.string());
  EXPECT_NE(not_a_root.status, 0) << not_a_root.output;
  EXPECT_NE(not_a_root.output.find("--root " + names.string() + ": is not a folder"), std::string::npos)
      << not_a_root.output;

  const fs::path pack = dir_.path() / "synth.h5";
  const Command packing = run_ile("data pack --root " + root().string() + " --out " + pack.string());
  ASSERT_EQ(packing.status, 0) << packing.output;
  EXPECT_NE(packing.output.find("wrote 120 images"), std::string::npos) << packing.output;

  const fs::path from_files = dir_.path() / "files";
  const fs::path from_pack = dir_.path() / "pack";
  const Command files_run = run_ile(core50_arguments() + " --output.dir " + from_files.string());
  ASSERT_EQ(files_run.status, 0) << files_run.output;
  const Command pack_run = run_ile(core50_arguments() + " --data.pack " + pack.string() + " --output.dir " +
                                   from_pack.string());
  ASSERT_EQ(pack_run.status, 0) << pack_run.output;

  const nlohmann::json files_results = read_json(from_files / "results.json");
  const nlohmann::json pack_results = read_json(from_pack / "results.json");
  ASSERT_EQ(files_results["steps"].size(), 4u);
  EXPECT_EQ(files_results["steps"][0]["seen_labels"], 2);  // o1 and o6 from s1
  EXPECT_EQ(files_results["steps"][3]["seen_samples"], 90);
  EXPECT_EQ(files_results["steps"][3]["tested"], 30);
  EXPECT_EQ(files_results["config"]["data"]["source"], "core50");
  EXPECT_EQ(files_results["config"]["data"]["scenario"], "nicv2_4");
  EXPECT_EQ(step_accuracies(files_results), step_accuracies(pack_results));
  EXPECT_EQ(files_results["final"]["clusters"], pack_results["final"]["clusters"]);
}

TEST_F(SyntheticCore50, SeveralRunsAreLearnedInTurnAndCompared) {
  std::string arguments = core50_arguments();
  arguments.replace(arguments.find(" --run 0"), 8, "");
  const fs::path out = dir_.path() / "runs", single = dir_.path() / "run1";
  const Command both = run_ile(arguments + " --run 0-1 --output.dir " + out.string());
  ASSERT_EQ(both.status, 0) << both.output;
  EXPECT_NE(both.output.find("repetition 2/2: run 1"), std::string::npos) << both.output;
  const Command one = run_ile(arguments + " --run 1 --output.dir " + single.string());
  ASSERT_EQ(one.status, 0) << one.output;
  const nlohmann::json run1 = read_json(out / "run-1" / "results.json");
  EXPECT_EQ(run1["config"]["data"]["run"], 1);
  EXPECT_EQ(run1["config"]["output"]["dir"], (out / "run-1").string());
  EXPECT_EQ(step_accuracies(run1), step_accuracies(read_json(single / "results.json")));
  // Run 1 learns the batches in another order, so its steps see other labels than run 0's.
  const nlohmann::json run0 = read_json(out / "run-0" / "results.json");
  EXPECT_EQ(run0["config"]["data"]["run"], 0);
  EXPECT_NE(run0["steps"][1]["seen_labels"], run1["steps"][1]["seen_labels"]);
  const std::string table = read_text(out / "runs.md");
  EXPECT_NE(table.find("over 2 runs"), std::string::npos) << table;
  EXPECT_NE(table.find("| inc+d | 2 |"), std::string::npos) << table;
  EXPECT_TRUE(fs::exists(out / "runs.csv"));

  const Command resumed = run_ile(arguments + " --run 0-1 --resume " + out.string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  EXPECT_NE(resumed.output.find("job 2/2: run 1: finished earlier"), std::string::npos) << resumed.output;

  for (const auto& [runs, refusal] : std::vector<std::pair<std::string, std::string>>{
           {"1-0", "a range runs upwards"}, {"0,1,0", "gives run 0 twice"}, {"x", "is not a run, a range"}}) {
    const Command refused = run_ile(arguments + " --run " + runs + " --output.dir " + (dir_.path() / "no").string());
    EXPECT_NE(refused.status, 0) << runs;
    EXPECT_NE(refused.output.find(refusal), std::string::npos) << refused.output;
  }
  const Command fashion = run_ile("run --data.run 0-1 --output.dir " + (dir_.path() / "no").string());
  EXPECT_NE(fashion.status, 0);
  EXPECT_NE(fashion.output.find("several runs are CORe50's, and data.source is fashion_mnist"), std::string::npos)
      << fashion.output;
  EXPECT_FALSE(fs::exists(dir_.path() / "no"));
}

TEST_F(SyntheticCore50, SubsampledTestAtIntermediateStepsAndBothAtTheEnd) {
  const fs::path out = dir_.path() / "subsampled";
  const Command command = run_ile(core50_arguments() + " --data.test_subsample 4 --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json results = read_json(out / "results.json");
  EXPECT_EQ(results["steps"][0]["tested"], 8);  // test lines 0, 4, ..., 28
  EXPECT_EQ(results["steps"][0]["test_subsample"], 4);
  EXPECT_EQ(results["steps"][3]["tested"], 30);
  EXPECT_EQ(results["steps"][3]["test_subsample"], 1);
  EXPECT_TRUE(results["final"].contains("accuracy_subsampled"));
  EXPECT_FALSE(results["steps"][0].contains("accuracy_subsampled"));
}

TEST_F(SyntheticCore50, CategoryLabelsAndMissingImages) {
  const fs::path out = dir_.path() / "category";
  fs::remove(root() / "core50_128x128" / "s3" / "o1" / "C_03_01_000.png");
  const Command strict = run_ile(core50_arguments() + " --output.dir " + out.string());
  EXPECT_NE(strict.status, 0);
  EXPECT_NE(strict.output.find("test_filelist.txt:1:"), std::string::npos) << strict.output;
  EXPECT_FALSE(fs::exists(out / "results.json"));

  const Command lenient = run_ile(core50_arguments() + " --data.allow_missing true --data.label_level category" +
                                  " --output.dir " + out.string());
  ASSERT_EQ(lenient.status, 0) << lenient.output;
  EXPECT_NE(lenient.output.find("skipped 1 listed images"), std::string::npos) << lenient.output;
  const nlohmann::json results = read_json(out / "results.json");
  EXPECT_EQ(results["steps"][3]["tested"], 29);
  EXPECT_EQ(results["steps"][3]["seen_labels"], 2);  // objects 1-10 are categories 0 and 1
}

TEST_F(SyntheticCore50, BenchDataComparesPngDecodeWithThePack) {
  const fs::path pack = dir_.path() / "bench.h5";
  const Command command = run_ile("bench data --root " + root().string() + " --pack " + pack.string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("packed 120 images"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("| PNG decode"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("| pack read"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("pack / PNG:"), std::string::npos) << command.output;
  const Command again = run_ile("bench data --root " + root().string() + " --pack " + pack.string() + " --out " +
                                (dir_.path() / "data.json").string());
  ASSERT_EQ(again.status, 0) << again.output;
  const nlohmann::json figures = read_json(dir_.path() / "data.json");
  EXPECT_EQ(figures["bench"], "data");
  EXPECT_EQ(figures["images"], 120);
  EXPECT_GT(figures["pack_speedup"].get<double>(), 0);
}

TEST(BenchMhri, LeaveOneUserOutOverThreeUsers) {
  TempDir dir{"ile-test-bench-mhri"};
  const fs::path root = dir.path() / "mhri";
  const std::vector<std::pair<std::string, cv::Scalar>> labels = {
      {"red_cup", {40, 40, 200}}, {"green_ball", {40, 200, 40}}, {"blue_box", {200, 40, 40}}};
  for (const std::string user : {"user1", "user2", "user3"})
    for (const auto& [label, colour] : labels)
      for (int i = 0; i < 3; ++i) {
        const fs::path folder = root / user / label;
        fs::create_directories(folder);
        cv::Mat image(16, 16, CV_8UC3, colour + cv::Scalar(i * 5, i * 5, i * 5));
        cv::imwrite((folder / (std::to_string(i) + ".png")).string(), image);
      }
  const fs::path out = dir.path() / "out";
  const Command command = run_ile("bench mhri --root " + root.string() +
                                  " --descriptor.kind hc_rgb --learner.variant inc --output.dir " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json summary = read_json(out / "mhri.json");
  ASSERT_EQ(summary["folds"].size(), 3u);
  EXPECT_EQ(summary["folds"][0]["fold"], "user1");
  EXPECT_EQ(summary["folds"][0]["steps"], 2);  // the other two users, one batch each
  EXPECT_DOUBLE_EQ(summary["accuracy_mean"].get<double>(), 1.0);  // pure colours
  EXPECT_DOUBLE_EQ(summary["accuracy_std"].get<double>(), 0.0);
  const nlohmann::json fold = read_json(out / "fold-user2" / "results.json");
  EXPECT_EQ(fold["steps"][1]["tested"], 9);
  std::ifstream md(out / "mhri.md");
  const std::string table{std::istreambuf_iterator<char>(md), {}};
  EXPECT_NE(table.find("| fold | 1 | 2 |"), std::string::npos) << table;
  EXPECT_NE(table.find("| user3 | 100.0 | 100.0 |"), std::string::npos) << table;
  EXPECT_NE(table.find("| Avg | 100.0 | 100.0 |"), std::string::npos) << table;
  EXPECT_NE(table.find("| Std | 0.0 | 0.0 |"), std::string::npos) << table;
  EXPECT_TRUE(fs::exists(out / "mhri.png"));
  EXPECT_TRUE(fs::exists(out / "mhri.csv"));
  // Each fold's first user teaches every label (experience 1), the second none: nothing to forget.
  EXPECT_DOUBLE_EQ(summary["folds"][0]["forgetting"].get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(summary["folds"][0]["bwt"].get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(summary["average_accuracy_mean"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(summary["forgetting_std"].get<double>(), 0.0);
  EXPECT_NE(table.find("| fold | avg acc | forgetting | BWT |"), std::string::npos) << table;
  EXPECT_NE(table.find("| user2 | 100.00 | 0.00 | 0.00 |"), std::string::npos) << table;

  // --seeds 2: every fold once per seed, each in its own folder, mean and std over all of them.
  const fs::path seeded = dir.path() / "seeded";
  const Command twice = run_ile("bench mhri --root " + root.string() + " --descriptor.kind hc_rgb --learner.variant " +
                                "inc --seeds 2 --output.dir " + seeded.string());
  ASSERT_EQ(twice.status, 0) << twice.output;
  const nlohmann::json both = read_json(seeded / "mhri.json");
  EXPECT_EQ(both["seeds"], 2);
  ASSERT_EQ(both["folds"].size(), 6u);
  EXPECT_EQ(both["folds"][3]["fold"], "user1");
  EXPECT_EQ(both["folds"][3]["seed"], 1);
  EXPECT_EQ(read_json(seeded / "fold-user1" / "seed-1" / "results.json")["config"]["run"]["seed"], 1);
  EXPECT_DOUBLE_EQ(both["accuracy_mean"].get<double>(), 1.0);
}

// A bench prints same-run ratios, no goals (those are the README's), and writes them as JSON for
// scripts/readme_figures.sh. Its GFLOP/s are the work of the shape asked for (2 x queries x centroids x dims
// multiply-adds, counted here from the flags) over its seconds, and no faster than a CPU can be.
TEST(BenchKnn, TimesTheShapeAskedForAgainstGemm) {
  TempDir dir{"ile-test-bench-knn"};
  const Command command = run_ile("bench knn --queries 64 --centroids 200 --dim 32 --k 3 --repeats 2 --threads 1 "
                                  "--out " + (dir.path() / "knn.json").string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(command.output.find("target"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("k-NN euclidean, 64 queries x 200 centroids x 32 dims, k = 3, 1 thread(s)"),
            std::string::npos)
      << command.output;
  const nlohmann::json figures = read_json(dir.path() / "knn.json");
  EXPECT_EQ(figures["bench"], "knn");
  EXPECT_EQ(figures["threads"], 1);
  const double flops = 2.0 * 64 * 200 * 32;
  for (const char* name : {"gemm", "knn"}) {
    const double seconds = figures[std::string(name) + "_seconds"].get<double>();
    const double gflops = flops / seconds / 1e9;
    EXPECT_LT(gflops, 1000) << name << ": faster than any CPU core";
    char row[128];
    std::snprintf(row, sizeof row, "%-10s %10.4f %10.1f\n", name, seconds, gflops);
    EXPECT_NE(command.output.find(row), std::string::npos) << row << command.output;
  }
  char ratio[64];
  std::snprintf(ratio, sizeof ratio, "knn / gemm = %.2f\n",
                figures["knn_seconds"].get<double>() / figures["gemm_seconds"].get<double>());
  EXPECT_NE(command.output.find(ratio), std::string::npos) << command.output;
}

TEST(BenchEncoder, TimesIleAndPyTorchWithTheOptimisedGraph) {
  TempDir dir{"ile-test-bench-encoder"};
  const Command command = run_ile("bench encoder --arch mobilenet_v2 --size 32 --batch 2 --iterations 1 --rounds 2 "
                                  "--out " + (dir.path() / "encoder.json").string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(command.output.find("target"), std::string::npos) << command.output;
  const nlohmann::json figures = read_json(dir.path() / "encoder.json");
  for (const char* measure : {"inference_optimized_channels_last", "train_channels_last"})
    EXPECT_GT(figures["ile"][measure]["best"].get<double>(), 0) << measure;
  EXPECT_GT(figures["pytorch"]["torchscript_optimized_inference"]["best"].get<double>(), 0);
  const double best_pytorch = std::max({figures["pytorch"]["eager_inference"]["best"].get<double>(),
                                        figures["pytorch"]["eager_channels_last_inference"]["best"].get<double>(),
                                        figures["pytorch"]["torchscript_optimized_inference"]["best"].get<double>()});
  double best_ile = 0;
  for (const auto& [name, spread] : figures["ile"].items())
    if (name.rfind("inference", 0) == 0) best_ile = std::max(best_ile, spread["best"].get<double>());
  EXPECT_DOUBLE_EQ(figures["ratios"]["inference"].get<double>(), best_ile / best_pytorch);
}

TEST(BenchKnn, RefusesAShapeThatNeedsTooMuchMemory) {
  const Command command = run_ile("bench knn --queries 1000000 --centroids 1000000 --dim 16");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("at most 8 GB is allowed"), std::string::npos) << command.output;
}

}  // namespace
