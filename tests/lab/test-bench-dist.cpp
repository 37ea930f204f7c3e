// End to end: `ile bench dist` and `ile bench contention`, tiny. What the figures are on this machine is the
// README's business; a test checks what the bench must get right whatever the machine: what it measured, that
// its tables are its JSON, and the threads each subject ran with. Run alone: both load the CPU on purpose.
#include "cli/ile_command.h"
#include "ile/data/temp_dir.h"
#include "ile/encoders/encoder.h"

#include "ile/runtime/threads.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <fstream>
#include <cstdio>
#include <string>
#include <thread>

#include <unistd.h>

namespace {

namespace fs = std::filesystem;
using ile::testing::read_json;
using ile::testing::run_ile;
using ile::TempDir;

// "%.1f" of `value`, as the bench's tables print it.
std::string one_decimal(double value) {
  char text[64];
  std::snprintf(text, sizeof text, "%.1f", value);
  return text;
}

TEST(BenchDist, AllReducesEachNetworksGradientsAndTablesItsJson) {
  TempDir dir("ile-test-bench-dist");
  const fs::path out = dir.path() / "dist.json";
  const auto command = run_ile("bench dist --size 32 --views 32 --epochs 1 --repeats 1 --allreduce-repeats 1"
                               " --small-repeats 5 --compute-repeats 1 --out " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json figures = read_json(out);
  EXPECT_EQ(figures["bench"], "dist");
  // The all-reduce carries one float per parameter of the network with ImageNet's 1000-class head.
  for (const char* arch : {"mobilenet_v2", "resnet50"}) {
    ile::encoders::EncoderOptions options;
    options.num_classes = 1000;
    std::int64_t parameters = 0;
    for (const at::Tensor& p : ile::encoders::make_encoder(arch, options)->parameters()) parameters += p.numel();
    EXPECT_EQ(figures["allreduce"][arch]["floats"].get<std::int64_t>(), parameters) << arch;
    EXPECT_NE(command.output.find("| " + std::string(arch) + " | " + std::to_string(parameters) + " |"),
              std::string::npos)
        << command.output;
  }
  // Each phase-2 layout's row is its JSON figure, and the cost line follows from the two 2-rank figures.
  const nlohmann::json& phase2 = figures["phase2"];
  const double synced = phase2["two_ranks_sync_batchnorm"].get<double>();
  const double unsynced = phase2["two_ranks_per_rank_batchnorm"].get<double>();
  for (const auto& [row, key] : std::vector<std::pair<std::string, std::string>>{
           {"| 1 rank x 2 threads | ", "one_rank_two_threads"},
           {"| 2 ranks x 1 thread, SyncBatchNorm | ", "two_ranks_sync_batchnorm"},
           {"| 2 ranks x 1 thread, per-rank BatchNorm | ", "two_ranks_per_rank_batchnorm"}})
    EXPECT_NE(command.output.find(row + one_decimal(phase2[key].get<double>()) + " |"), std::string::npos)
        << row << "\n" << command.output;
  EXPECT_NEAR(phase2["sync_batchnorm_cost"].get<double>(), unsynced / synced - 1, 1e-12);
  EXPECT_NE(command.output.find("SyncBatchNorm costs " + one_decimal(100 * (unsynced / synced - 1)) + "%"),
            std::string::npos)
      << command.output;
  EXPECT_NE(command.output.find("| views per rank and step |"), std::string::npos) << command.output;
  // SyncBatchNorm's cost broken down: the small all-reduces inside phase 2 were timed (every layer, both ways),
  // and alone in a tight loop for each channel count.
  EXPECT_GT(phase2["sync_batchnorm_us_per_allreduce"].get<double>(), 0);
  EXPECT_NE(command.output.find("| its 104 small all-reduces (52 layers, forward and backward), " +
                                std::to_string(static_cast<int>(std::lround(phase2["sync_batchnorm_us_per_allreduce"].get<double>()))) +
                                " us each inside phase 2"),
            std::string::npos)
      << command.output;
  for (const char* channels : {"32", "96", "320", "1280"})
    EXPECT_GT(figures["small_allreduce_us"][channels].get<double>(), 0) << channels;
  // The gradient all-reduce with and without overlap: after backward, all of it waits after backward.
  EXPECT_GT(phase2["two_ranks_gradients_after_backward"].get<double>(), 0);
  EXPECT_GT(phase2["exposed_gradient_seconds_after_backward"].get<double>(), 0);
  EXPECT_GE(phase2["exposed_gradient_seconds"].get<double>(), 0);
  EXPECT_NE(command.output.find("| after backward | " +
                                one_decimal(phase2["two_ranks_gradients_after_backward"].get<double>()) + " | " +
                                one_decimal(1e3 * phase2["exposed_gradient_seconds_after_backward"].get<double>()) +
                                " |"),
            std::string::npos)
      << command.output;
}

// --hosts netns: two network namespaces joined by a veth link shaped to 1 Gbit/s (needs root, else skipped with
// the script's reason). The shaping is real (the gradient all-reduce cannot beat the link's rate), the model's
// figure is the model's formula, and the projection takes the measured link instead of the stated one.
TEST(BenchDist, AcrossAShapedLinkMeasuresBesideTheModelAndProjectsWithTheLink) {
  const std::string script = ile::testing::source_dir() + "/scripts/netns_hosts.sh";
  const std::string probe = "ilep" + std::to_string(getpid() % 100000);
  const auto made = ile::testing::run_shell(script + " up " + probe + " 1gbit 2>&1");
  ile::testing::run_shell(script + " down " + probe);
  if (made.status == 3) GTEST_SKIP() << made.output;
  ASSERT_EQ(made.status, 0) << made.output;
  TempDir dir("ile-test-bench-dist");
  const fs::path project = dir.path() / "project.json";
  std::ofstream(project) << R"({"scenario": "test", "projected_seconds": {"describe": 100, "phase2": 1000},
                               "stored": [32, 64], "epochs_all": 2})";
  const fs::path out = dir.path() / "dist.json";
  const auto command = run_ile("bench dist --size 32 --views 32 --epochs 1 --repeats 1 --allreduce-repeats 3"
                               " --small-repeats 5 --compute-repeats 1 --hosts netns --rates 1gbit --netns-script " +
                               script + " --projection " + project.string() + " --out " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  const nlohmann::json figures = read_json(out);
  const nlohmann::json& link = figures["links"]["1gbit"];
  const double bytes = 4.0 * figures["allreduce"]["mobilenet_v2"]["floats"].get<double>();
  // A 2-rank ring sends each rank's half each way: the whole tensor crosses the link once per direction.
  EXPECT_GT(link["gradient_seconds"].get<double>(), 0.95 * bytes / 125e6) << command.output;
  EXPECT_NEAR(link["model_gradient_seconds"].get<double>(), bytes / 125e6 + 2 * 100e-6, 1e-9);
  EXPECT_GT(link["step_seconds"].get<double>(), 0);
  EXPECT_GT(link["small_seconds"]["32"].get<double>(), 0);
  const nlohmann::json& used = figures["projection"]["links"]["1gbit"];
  EXPECT_TRUE(used["measured"].get<bool>());
  EXPECT_DOUBLE_EQ(used["latency_seconds"].get<double>(), link["small_seconds"]["32"].get<double>());
  EXPECT_LT(8 * used["bytes_per_second"].get<double>(), 1.05e9);  // no faster than the link
  EXPECT_FALSE(figures["projection"]["links"]["10gbit"]["measured"].get<bool>());  // not measured: the model's
  EXPECT_NE(command.output.find("| 1gbit | " + one_decimal(1e3 * link["gradient_seconds"].get<double>()) + " | "),
            std::string::npos)
      << command.output;
  EXPECT_EQ(ile::testing::run_shell("ip netns list | grep -c '^ilebench' || true").output, "0\n")
      << "the bench left its namespaces behind";
}

// Every load and subject measured, each subject's threads as its policy says (a fixed count is kept, `auto`
// leaves the cores the load takes), ratios to alone, and the competitors it started gone afterwards.
TEST(BenchContention, MeasuresEverySubjectUnderEveryLoadWithTheThreadsItsPolicyGives) {
  const int cores = static_cast<int>(std::thread::hardware_concurrency());
  TempDir dir("ile-test-bench-dist");
  const fs::path out = dir.path() / "contention.json";
  const auto command = run_ile("bench contention --size 32 --views 4 --train-batch 4 --seconds 0.1 --python false"
                               " --loads busy-thread,libtorch-job --out " + out.string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("| load | subject | describe img/s | ratio to alone |"), std::string::npos)
      << command.output;
  const nlohmann::json figures = read_json(out);
  EXPECT_EQ(figures["bench"], "contention");
  const std::string bounded = "GOMP_SPINCOUNT=" + std::to_string(ile::runtime::kSpinCount);
  const std::string ile_default = "ile, 2 threads (default: " + bounded + ", " +
                                  std::to_string(ile::runtime::kShortSpinCount) +
                                  " spins while other processes take the cores)";
  for (const char* load : {"alone", "busy-thread", "libtorch-job"})
    for (const std::string subject : {ile_default, std::string("ile, 2 threads, OMP_WAIT_POLICY=PASSIVE"),
                                      std::string("ile, threads auto"), std::string("ile, 2 threads, GOMP_SPINCOUNT=0"),
                                      "ile, 2 threads, " + bounded, std::string("ile, 2 threads, GOMP_SPINCOUNT=300000")}) {
      const nlohmann::json& r = figures["loads"][load][subject];
      const nlohmann::json& alone = figures["loads"]["alone"][subject];
      EXPECT_GT(r["describe"].get<double>(), 0) << load << ", " << subject;
      EXPECT_NEAR(r["describe_ratio"].get<double>(), r["describe"].get<double>() / alone["describe"].get<double>(),
                  1e-12);
      EXPECT_NEAR(r["step_ratio"].get<double>(), r["step"].get<double>() / alone["step"].get<double>(), 1e-12);
      if (subject != "ile, threads auto") EXPECT_EQ(r["threads_at_start"], 2) << load << ", " << subject;
    }
  // Each subject ran under the OpenMP wait it is named after: ile bounds the spinning by itself (it starts itself
  // again with GOMP_SPINCOUNT set) and spins less under load, a setting given to it wins (also under load).
  const nlohmann::json& alone = figures["loads"]["alone"];
  EXPECT_EQ("ile, 2 threads (default: " + alone[ile_default]["openmp_wait"].get<std::string>() + ")", ile_default);
  EXPECT_EQ(alone["ile, 2 threads, " + bounded]["openmp_wait"], bounded);
  EXPECT_EQ(alone["ile, 2 threads, OMP_WAIT_POLICY=PASSIVE"]["openmp_wait"], "OMP_WAIT_POLICY=PASSIVE");
  EXPECT_EQ(alone["ile, 2 threads, GOMP_SPINCOUNT=0"]["openmp_wait"], "GOMP_SPINCOUNT=0");
  const nlohmann::json& loads = figures["loads"];
  EXPECT_EQ(loads["alone"]["ile, threads auto"]["threads_at_start"], cores);
  EXPECT_EQ(loads["busy-thread"]["ile, threads auto"]["threads_at_start"], std::max(1, cores - 1));
  EXPECT_EQ(ile::testing::run_shell("pgrep -f 'bench contention --[c]ompetitor' | wc -l").output, "0\n");
}

}  // namespace
