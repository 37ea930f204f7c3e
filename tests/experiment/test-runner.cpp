// The experiment stage runs what `ile run`, `ile ablate`, `ile forgetting` and `ile bench mhri` ask for, without
// the command line: every protocol a plan of jobs through run_jobs. results.json, the refusal of an earlier run,
// resuming, repetitions, the ablation and leave-one-user-out folds, read from the files.
#include "ile/data/temp_dir.h"
#include "ile/dist/world.h"
#include "ile/experiment/runner.h"
#include "ile/io/atomic_file.h"

#include <ATen/Parallel.h>
#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include <filesystem>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;
using ile::experiment::ExperimentSpec;
using ile::experiment::Variant;

// Debian's Fashion-MNIST, 4 training and 4 test images a class, as 8x8 raw pixels: 5 batches in a second.
ExperimentSpec small_run(const fs::path& out) {
  ExperimentSpec spec;
  spec.data.fashion.train_per_class = 4;
  spec.data.fashion.test_per_class = 4;
  spec.descriptor.kind = "raw";
  spec.descriptor.size = 8;
  spec.variant = Variant::parse("inc+d");
  spec.memory.cap = 2;
  spec.output_dir = out;
  return spec;
}

using ile::experiment::Plan;
using ile::experiment::RunOptions;

// Runs `plan` in one process, as a library caller would; returns the last job's results.json.
nlohmann::json run(const Plan& plan, RunOptions options = {}) {
  ile::experiment::NoDisplay display;
  const std::vector<nlohmann::json> results = ile::experiment::run_jobs(plan, options, ile::experiment::alone(), display);
  return results.empty() ? nlohmann::json() : results.back();
}

std::vector<double> accuracies(const nlohmann::json& results) {
  std::vector<double> each;
  for (const nlohmann::json& step : results.at("steps")) each.push_back(step.at("accuracy").get<double>());
  return each;
}

TEST(Runner, WritesTheRunThatRunVariantLearns) {
  ile::TempDir dir("ile-test-runner");
  ExperimentSpec spec = small_run(dir.path() / "run");
  spec.threads = 1;  // the runner applies run.threads itself, as it would for any library caller
  at::set_num_threads(2);
  const nlohmann::json results = run(ile::experiment::run_plan(spec));
  EXPECT_EQ(at::get_num_threads(), 1);
  EXPECT_EQ(results, ile::io::read_json_file(spec.output_dir / "results.json"));
  EXPECT_TRUE(fs::exists(spec.output_dir / "steps.csv"));
  EXPECT_EQ(results.at("runtime").at("threads"), 1);
  EXPECT_EQ(results.at("runtime").at("ranks"), 1);
  EXPECT_EQ(results.at("config").at("memory").at("cap"), 2);

  ile::experiment::NoDisplay display;
  const ile::experiment::VariantRun run =
      ile::experiment::run_variant(ile::experiment::load_stream(spec), spec, display, ile::dist::alone());
  ASSERT_EQ(run.record.steps.size(), 5u);
  ASSERT_EQ(results.at("steps").size(), 5u);
  EXPECT_DOUBLE_EQ(accuracies(results).back(), run.record.steps.back().evaluation.accuracy);
  EXPECT_EQ(run.record.steps.back().clusters, 20u);  // memory.cap 2 of each of 10 labels
}

TEST(Runner, RefusesAnEarlierRunUnlessResumedOrOverwritten) {
  ile::TempDir dir("ile-test-runner");
  ExperimentSpec spec = small_run(dir.path() / "run");
  spec.checkpoint_every = 2;
  const nlohmann::json first = run(ile::experiment::run_plan(spec));
  try {
    run(ile::experiment::run_plan(spec));
    ADD_FAILURE() << "a second run into the same folder was not refused";
  } catch (const ile::experiment::EarlierRun& e) {
    EXPECT_NE(std::string(e.what()).find("holds an earlier run"), std::string::npos) << e.what();
    EXPECT_EQ(e.dir(), spec.output_dir);
    EXPECT_EQ(e.files(), "results.json and 4 more");  // steps.csv, accuracy.png, 2 checkpoints
  }
  // Interrupted after its last checkpoint (of the last batch): resuming learns nothing more, same results.
  fs::remove(spec.output_dir / "results.json");
  const nlohmann::json resumed = run(ile::experiment::run_plan(spec), {true, false});
  EXPECT_EQ(accuracies(resumed), accuracies(first));
  ExperimentSpec other = spec;
  other.memory.cap = 3;
  EXPECT_THROW(run(ile::experiment::run_plan(other), {true, false}),
               std::runtime_error);  // a config that changes results does not resume
  const nlohmann::json replaced = run(ile::experiment::run_plan(other), {false, true});
  EXPECT_EQ(replaced.at("config").at("memory").at("cap"), 3);
}

TEST(Runner, RepetitionsGoToTheirFoldersAndAreCompared) {
  ile::TempDir dir("ile-test-runner");
  ExperimentSpec spec = small_run(dir.path() / "seeds");
  spec.seeds = 2;
  const Plan plan = ile::experiment::run_plan(spec);
  ASSERT_EQ(plan.jobs.size(), 2u);
  EXPECT_EQ(plan.jobs[0].spec.output_dir, spec.output_dir / "seed-0");
  EXPECT_EQ(plan.jobs[1].spec.output_dir, spec.output_dir / "seed-1");
  EXPECT_EQ(plan.jobs[1].spec.train.finetune.seed, 1u);  // every seed key moves
  EXPECT_EQ(plan.jobs[1].spec.data.fashion.seed, 1u);
  const nlohmann::json last = run(plan);
  EXPECT_EQ(last.at("config").at("run").at("seed"), 1);
  EXPECT_EQ(last, ile::io::read_json_file(spec.output_dir / "seed-1" / "results.json"));
  EXPECT_TRUE(fs::exists(spec.output_dir / "seed-0" / "results.json"));
  EXPECT_TRUE(fs::exists(spec.output_dir / "seeds.md"));
  // Resuming a finished set reads both back, learning nothing again.
  const auto modified = fs::last_write_time(spec.output_dir / "seed-0" / "results.json");
  const nlohmann::json again = run(plan, {true, false});
  EXPECT_EQ(again, last);
  EXPECT_EQ(fs::last_write_time(spec.output_dir / "seed-0" / "results.json"), modified);
}

TEST(Runner, TheAblationWritesEachVariantAndTheComparison) {
  ile::TempDir dir("ile-test-runner");
  const ExperimentSpec spec = small_run(dir.path() / "ablation");
  run(ile::experiment::ablation_plan(spec, {"off", "inc", "inc+d"}));
  for (const char* variant : {"off", "inc", "inc+d"}) {
    const nlohmann::json results = ile::io::read_json_file(spec.output_dir / variant / "results.json");
    EXPECT_EQ(results.at("config").at("learner").at("variant"), variant);
  }
  EXPECT_EQ(ile::io::read_json_file(spec.output_dir / "off" / "results.json").at("steps").size(), 1u);
  EXPECT_TRUE(fs::exists(spec.output_dir / "ablation.md"));
}

std::string message_of(const std::function<nlohmann::json()>& call) {
  try {
    call();
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "(no error)";
}

// An ablation never replaces an earlier one unasked; --resume reads its finished variants back and runs the rest.
TEST(Runner, AnEarlierAblationIsRefusedResumedOrOverwritten) {
  ile::TempDir dir("ile-test-runner");
  ExperimentSpec spec = small_run(dir.path() / "ablation");
  const std::vector<std::string> variants{"inc", "inc+d"};
  run(ile::experiment::ablation_plan(spec, variants));
  const fs::path inc = spec.output_dir / "inc" / "results.json";
  const std::string first = ile::io::read_json_file(inc).dump();
  const auto modified = fs::last_write_time(inc);

  ExperimentSpec other = spec;
  other.memory.k = 3;
  const std::string refused = message_of([&] { return run(ile::experiment::ablation_plan(other, variants)); });
  EXPECT_NE(refused.find("holds an earlier ablation"), std::string::npos) << refused;
  EXPECT_EQ(refused.find("--"), std::string::npos) << "the experiment stage names no flag: " << refused;
  EXPECT_EQ(ile::io::read_json_file(inc).dump(), first);

  const std::string changed =
      message_of([&] { return run(ile::experiment::ablation_plan(other, variants), {true, false}); });
  EXPECT_NE(changed.find("memory.k: 5 -> 3"), std::string::npos) << changed;

  // inc+d was interrupted: resuming learns it alone and compares both again.
  fs::remove(spec.output_dir / "inc+d" / "results.json");
  fs::remove(spec.output_dir / "ablation.md");
  run(ile::experiment::ablation_plan(spec, variants), {true, false});
  EXPECT_EQ(fs::last_write_time(inc), modified) << "a finished variant is read back, not learned again";
  EXPECT_TRUE(fs::exists(spec.output_dir / "inc+d" / "results.json"));
  EXPECT_TRUE(fs::exists(spec.output_dir / "ablation.md"));

  run(ile::experiment::ablation_plan(other, variants), {false, true});
  EXPECT_EQ(ile::io::read_json_file(inc).at("config").at("memory").at("k"), 3);
}

// The forgetting probes write each probe's run, so that they too refuse an earlier set and resume one.
TEST(Runner, TheForgettingProbesWriteEachProbeAndResume) {
  ile::TempDir dir("ile-test-runner");
  ExperimentSpec spec = small_run(dir.path() / "forgetting");
  spec.data.fashion.train_per_class = 3;
  spec.data.fashion.test_per_class = 2;
  spec.descriptor.kind = "mobilenet_v2";
  spec.descriptor.encoder.input_size = 32;
  spec.train.finetune.head_epochs = 1;
  spec.train.finetune.all_epochs = 1;
  run(ile::experiment::forgetting_plan(spec));
  for (const char* probe : {"new-data-only", "selection", "all-data"})
    EXPECT_TRUE(fs::exists(spec.output_dir / probe / "results.json")) << probe;
  EXPECT_TRUE(fs::exists(spec.output_dir / "forgetting.md"));
  const std::string refused = message_of([&] { return run(ile::experiment::forgetting_plan(spec)); });
  EXPECT_NE(refused.find("holds an earlier forgetting"), std::string::npos) << refused;
  const auto modified = fs::last_write_time(spec.output_dir / "selection" / "results.json");
  fs::remove(spec.output_dir / "all-data" / "results.json");
  run(ile::experiment::forgetting_plan(spec), {true, false});
  EXPECT_EQ(fs::last_write_time(spec.output_dir / "selection" / "results.json"), modified);
  EXPECT_TRUE(fs::exists(spec.output_dir / "all-data" / "results.json"));
}

// Leave-one-user-out is a plan like the others: one job per held-out user, merged into mhri.json and mhri.md,
// and resumable.
TEST(Runner, LeaveOneUserOutFoldsAreJobsMergedIntoTheReport) {
  ile::TempDir dir("ile-test-runner");
  const fs::path root = dir.path() / "mhri";
  const std::vector<std::pair<std::string, cv::Scalar>> labels = {{"red", {40, 40, 200}}, {"green", {40, 200, 40}}};
  for (const std::string user : {"ann", "bob", "cid"})
    for (const auto& [label, colour] : labels)
      for (int i = 0; i < 2; ++i) {
        fs::create_directories(root / user / label);
        cv::imwrite((root / user / label / (std::to_string(i) + ".png")).string(),
                    cv::Mat(8, 8, CV_8UC3, colour + cv::Scalar(i * 9, i * 9, i * 9)));
      }
  ExperimentSpec spec;
  spec.data.source = "mhri";
  spec.data.core50.root = root;
  spec.descriptor.kind = "hc_rgb";
  spec.variant = Variant::parse("inc");
  spec.output_dir = dir.path() / "out";
  const Plan plan = ile::experiment::leave_one_out_plan(spec);
  ASSERT_EQ(plan.jobs.size(), 3u);
  EXPECT_EQ(plan.jobs[1].name, "bob");
  EXPECT_EQ(plan.jobs[1].spec.output_dir, spec.output_dir / "fold-bob");
  run(plan);
  const nlohmann::json report = ile::io::read_json_file(spec.output_dir / "mhri.json");
  ASSERT_EQ(report.at("folds").size(), 3u);
  EXPECT_EQ(report.at("folds")[2].at("fold"), "cid");
  EXPECT_EQ(report.at("folds")[2].at("steps"), 2);  // the two other users, one batch each
  EXPECT_DOUBLE_EQ(report.at("accuracy_mean").get<double>(), 1.0);  // pure colours
  EXPECT_TRUE(fs::exists(spec.output_dir / "mhri.md"));
  EXPECT_THROW(run(plan), ile::experiment::EarlierRun);
  const auto modified = fs::last_write_time(spec.output_dir / "fold-ann" / "results.json");
  fs::remove(spec.output_dir / "fold-cid" / "results.json");
  run(plan, {true, false});
  EXPECT_EQ(fs::last_write_time(spec.output_dir / "fold-ann" / "results.json"), modified);
  EXPECT_EQ(ile::io::read_json_file(spec.output_dir / "mhri.json"), report);
}

}  // namespace
