// `ile bench ros`: a master of its own, ile-ros fed a stream, figures that add up; nothing left running.
#include "cli/ile_command.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>

namespace {

namespace fs = std::filesystem;
using ile::testing::run_ile;

TEST(BenchRos, MeasuresTheNodesLatencyBesideTheRecognizersAndStopsWhatItStarted) {
  const ile::TempDir dir("ile-test-bench-ros");
  std::string failure;
  const fs::path bundle = ile::testing::make_raw_bundle(dir.path(), 10, failure);
  ASSERT_EQ(failure, "");

  const fs::path figures_file = dir.path() / "ros.json";
  const auto bench = run_ile("bench ros --bundle " + bundle.string() + " --seconds 1.5 --rate 20 --threads 1,auto "
                             "--repeats 20 --out " + figures_file.string());
  ASSERT_EQ(bench.status, 0) << bench.output;
  EXPECT_NE(bench.output.find("| ~threads | p50 ms | p99 ms | Recognizer::classify p99 ms |"), std::string::npos)
      << bench.output;
  const nlohmann::json figures = ile::testing::read_json(figures_file);
  for (const char* threads : {"1", "auto"}) {
    const nlohmann::json& f = figures["threads"][threads];
    EXPECT_GE(f["frames"].get<int>(), 25) << threads;  // 20 Hz for 1.5 s
    EXPECT_GT(f["recognised"].get<int>(), 0) << threads;
    EXPECT_EQ(f["dropped"].get<int>(), f["frames"].get<int>() - f["recognised"].get<int>()) << threads;
    EXPECT_GT(f["p50_ms"].get<double>(), 0) << threads;
    EXPECT_LE(f["p50_ms"].get<double>(), f["p99_ms"].get<double>()) << threads;
    EXPECT_GT(f["classify_p99_ms"].get<double>(), 0) << threads;
    EXPECT_GT(f["classify_at_rate_p99_ms"].get<double>(), 0) << threads;
    EXPECT_DOUBLE_EQ(f["p99_ratio_to_classify_at_rate"].get<double>(),
                     f["p99_ms"].get<double>() / f["classify_at_rate_p99_ms"].get<double>()) << threads;
    EXPECT_GE(f["node_cores"].get<double>(), 0) << threads;  // clock ticks: may be 0 over 1.5 s
    EXPECT_LT(f["longest_gap_seconds"].get<double>(), 1.0) << threads;
  }
  // Neither its master nor its node outlives the bench ([h]: not this shell's own command line).
  const std::string marker = "on a master at http://127.0.0.1:";
  const std::size_t at = bench.output.find(marker);
  ASSERT_NE(at, std::string::npos) << bench.output;
  const int port = std::stoi(bench.output.substr(at + marker.size()));
  EXPECT_EQ(ile::testing::run_shell("pgrep -f 'rosmaster --core -p " + std::to_string(port) + "$' | wc -l").output,
            "0\n");
  EXPECT_EQ(ile::testing::run_shell("pgrep -f '__name:=ile_benc[h]' | wc -l").output, "0\n");

  EXPECT_NE(bench.output.find("no retrain row: " + bundle.string() + " holds no views"), std::string::npos)
      << bench.output;
  EXPECT_FALSE(figures.contains("retraining"));

  const auto bad = run_ile("bench ros --bundle " + bundle.string() + " --threads two");
  EXPECT_NE(bad.status, 0);
  EXPECT_NE(bad.output.find("\"two\" is neither an integer nor auto"), std::string::npos) << bad.output;
}

// On a bundle with views, the retrain row: the stream for as long as a ~retrain goal runs, the user's bundle
// left as it was.
TEST(BenchRos, MeasuresTheStreamDuringARetrain) {
  const ile::TempDir dir("ile-test-bench-ros-retrain");
  const auto trained = run_ile("run --data.train_per_class 10 --data.test_per_class 2 --data.classes_per_batch 5"
                               " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+d"
                               " --memory.cap 2 --quiet --output.dir " + (dir.path() / "run").string());
  ASSERT_EQ(trained.status, 0) << trained.output;
  const fs::path bundle = dir.path() / "bundle";
  const auto exported = run_ile("export --with-views --checkpoint " +
                                (dir.path() / "run" / "checkpoints" / "step-000002.h5").string() + " --out " +
                                bundle.string());
  ASSERT_EQ(exported.status, 0) << exported.output;
  const std::string manifest = ile::testing::read_text(bundle / "manifest.json");

  const fs::path figures_file = dir.path() / "ros.json";
  const auto bench = run_ile("bench ros --bundle " + bundle.string() + " --seconds 1 --rate 20 --threads auto "
                             "--repeats 20 --retrain-epochs 1,30 --out " + figures_file.string());
  ASSERT_EQ(bench.status, 0) << bench.output;
  EXPECT_NE(bench.output.find("| auto, during a ~retrain |"), std::string::npos) << bench.output;
  const nlohmann::json f = ile::testing::read_json(figures_file)["retraining"];
  EXPECT_GT(f["recognised"].get<int>(), 0);
  EXPECT_GT(f["retrain_seconds"].get<double>(), 0);
  EXPECT_NE(f["retrain_message"].get<std::string>().find("model version 1"), std::string::npos) << f.dump();
  EXPECT_EQ(f["dropped"].get<int>(), f["frames"].get<int>() - f["recognised"].get<int>());
  EXPECT_EQ(ile::testing::read_text(bundle / "manifest.json"), manifest);  // retrained on a copy
  EXPECT_EQ(ile::testing::run_shell("pgrep -f '__name:=ile_benc[h]' | wc -l").output, "0\n");
}

}  // namespace
