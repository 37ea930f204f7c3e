// End to end on 127.0.0.1: `ile launch`, one run on two ranks against the same run on one, a rank with another
// config, and a rank that dies mid-run.
#include "cli/ile_command.h"
#include "ile/dist/world.h"
#include "ile/io/checkpoint.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <torch/torch.h>

#include <signal.h>
#include <sys/wait.h>

#include <chrono>
#include <fstream>
#include <future>
#include <optional>
#include <regex>
#include <sstream>
#include <thread>

namespace {

namespace fs = std::filesystem;
using ile::dist::free_port;
using ile::testing::read_json;
using ile::testing::read_text;
using ile::testing::run_ile;
using ile::testing::child_with;
using ile::testing::environment_of;
using ile::testing::start_ile;
using ile::TempDir;

const std::string kRun = ile::testing::kSmallFinetuningRun + " --quiet";

// Waits for `pid` for at most `limit`; returns its wait status, or nullopt (and kills it) on time-out.
std::optional<int> wait_for(pid_t pid, std::chrono::seconds limit) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    if (waitpid(pid, &status, WNOHANG) == pid) return status;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
  return std::nullopt;
}

// Polls `log` until `ready(text)` or `limit`; returns whether it got there.
template <typename Ready>
bool wait_for_log(const fs::path& log, Ready&& ready, std::chrono::seconds limit = std::chrono::seconds(300),
                  std::chrono::milliseconds interval = std::chrono::milliseconds(10)) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < deadline) {
    if (ready(read_text(log))) return true;
    std::this_thread::sleep_for(interval);
  }
  return false;
}

std::vector<std::string> rank_environment(int rank, int port) {
  return {"WORLD_SIZE=2", "RANK=" + std::to_string(rank), "MASTER_ADDR=127.0.0.1",
          "MASTER_PORT=" + std::to_string(port), "OMP_NUM_THREADS=1"};
}

TEST(Launch, GivesEachRankTorchrunsEnvironmentAndPrefixesItsLines) {
  const auto command = run_ile(
      "launch --nproc 2 --threads-per-rank 1 -- sh -c "
      "'echo env $WORLD_SIZE $RANK $LOCAL_RANK $LOCAL_WORLD_SIZE $OMP_NUM_THREADS $MASTER_ADDR; echo to-stderr >&2'");
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("[rank 0] env 2 0 0 2 1 127.0.0.1\n"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("[rank 1] env 2 1 1 2 1 127.0.0.1\n"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("[rank 1] to-stderr\n"), std::string::npos) << command.output;
}

TEST(Launch, StopsEveryRankWhenOneFailsAndLeavesNoOrphan) {
  const auto start = std::chrono::steady_clock::now();
  // Rank 0's shell waits on a child: the launcher must stop that grandchild too.
  const auto command = run_ile(
      "launch --nproc 2 --grace 2 -- sh -c 'if [ \"$RANK\" = 1 ]; then exit 3; fi; sleep 3517; echo unreachable'");
  EXPECT_EQ(command.status, 3) << command.output;
  EXPECT_NE(command.output.find("rank 1 failed (exit status 3)"), std::string::npos) << command.output;
  EXPECT_EQ(command.output.find("unreachable"), std::string::npos) << command.output;
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(30));
  EXPECT_NE(ile::testing::run_shell("pgrep -f 'sleep 351[7]' >/dev/null; echo $?").output, "0\n")
      << "a rank's child outlived the launcher";
}

// A rank that fails at once (here a manifest that does not exist) fails the same way again: the launcher stops
// after that first repeat instead of using up its restarts.
TEST(Launch, StopsRestartingARankThatFailsTheSameWayTwice) {
  TempDir dir("ile-test-dist");
  const auto command = run_ile("launch --nproc 2 --threads-per-rank 1 --max-restarts 3 --grace 2 -- ile run --quiet"
                               " --data.source manifest --data.manifest " + (dir.path() / "missing.csv").string() +
                               " --output.dir " + (dir.path() / "out").string());
  EXPECT_NE(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("launch: restart 1/3: rank "), std::string::npos) << command.output;
  EXPECT_TRUE(std::regex_search(command.output, std::regex("restart 1/3: rank [01] exited with status [0-9]+ before its first step")))
      << command.output;
  EXPECT_EQ(command.output.find("restart 2/3"), std::string::npos) << command.output;
  EXPECT_NE(command.output.find("the attempt before failed the same way: not restarting"), std::string::npos)
      << command.output;
}

// Two hosts' launchers (here both on 127.0.0.1) agree on restarts through host 0's store: a rank of host 1 dies,
// and both hosts start their ranks again.
TEST(Launch, LaunchersOfSeveralHostsRestartTogether) {
  TempDir dir("ile-test-dist");
  const fs::path script = dir.path() / "rank.sh";
  // The healthy ranks work long enough for rank 3's death to reach host 0 before they end: host 1's launcher
  // starts its ranks up to a second after host 0's (with 3 s, host 0's ranks sometimes finished first).
  std::ofstream(script) << "echo attempt $TORCHELASTIC_RESTART_COUNT run $TORCHELASTIC_RUN_ID\n"
                           "if [ \"$RANK\" = 3 ] && [ \"$TORCHELASTIC_RESTART_COUNT\" = 0 ]; then sleep 1; kill -9 $$; fi\n"
                           "sleep 6\n";
  const int port = free_port();
  const std::string common = "launch --nproc 2 --nnodes 2 --max-restarts 2 --grace 2 --timeout 30 --master_addr "
                             "127.0.0.1 --master_port " + std::to_string(port);
  const pid_t host0 = start_ile(common + " --node_rank 0 -- sh " + script.string(), dir.path() / "host0.log");
  const pid_t host1 = start_ile(common + " --node_rank 1 -- sh " + script.string(), dir.path() / "host1.log");
  const std::optional<int> status0 = wait_for(host0, std::chrono::seconds(90));
  const std::optional<int> status1 = wait_for(host1, std::chrono::seconds(30));
  const std::string log0 = read_text(dir.path() / "host0.log"), log1 = read_text(dir.path() / "host1.log");
  ASSERT_TRUE(status0 && status1) << log0 << log1;
  EXPECT_TRUE(WIFEXITED(*status0) && WEXITSTATUS(*status0) == 0) << log0;
  EXPECT_TRUE(WIFEXITED(*status1) && WEXITSTATUS(*status1) == 0) << log1;
  for (const std::string* log : {&log0, &log1}) {
    EXPECT_NE(log->find("launch: restart 1/2: rank 3 killed by signal 9 (SIGKILL)"), std::string::npos) << *log;
    EXPECT_NE(log->find("attempt 1 run "), std::string::npos) << *log;
    EXPECT_EQ(log->find("restart 2/2"), std::string::npos) << *log;
  }
  // One launch, one id, on both hosts.
  const std::smatch id0 = [&] { std::smatch m; std::regex_search(log0, m, std::regex("attempt 0 run ([0-9a-f]+)")); return m; }();
  EXPECT_NE(log1.find("attempt 0 run " + id0[1].str()), std::string::npos) << log0 << log1;
}

// A host whose launcher is gone (kill -9 of it: its ranks die with it) is not restarted into: the other host's
// launcher stops with an error naming it.
TEST(Launch, AHostWhoseLauncherIsGoneStopsTheOthers) {
  TempDir dir("ile-test-dist");
  const fs::path go = dir.path() / "go";
  const fs::path script = dir.path() / "rank.sh";
  // Host 0's ranks fail once host 1 is gone, as a rank does when its peers vanish.
  std::ofstream(script) << "while [ ! -e " << go.string() << " ]; do sleep 0.1; done\nexit 1\n";
  const int port = free_port();
  const std::string common = "launch --nproc 1 --nnodes 2 --max-restarts 3 --grace 2 --timeout 20 --master_addr "
                             "127.0.0.1 --master_port " + std::to_string(port);
  const pid_t host0 = start_ile(common + " --node_rank 0 -- sh " + script.string(), dir.path() / "host0.log");
  const pid_t host1 = start_ile(common + " --node_rank 1 -- sleep 600", dir.path() / "host1.log");
  ASSERT_TRUE(wait_for_log(dir.path() / "host1.log", [](const std::string& text) {
    return text.find("ranks 1..1 of 2") != std::string::npos;
  }, std::chrono::seconds(30))) << read_text(dir.path() / "host1.log");
  std::this_thread::sleep_for(std::chrono::seconds(2));  // host 1 has beaten
  kill(host1, SIGKILL);
  waitpid(host1, nullptr, 0);
  std::ofstream(go).flush();
  const std::optional<int> status = wait_for(host0, std::chrono::seconds(60));
  const std::string log = read_text(dir.path() / "host0.log");
  ASSERT_TRUE(status.has_value()) << log;
  EXPECT_TRUE(WIFEXITED(*status) && WEXITSTATUS(*status) != 0) << log;
  EXPECT_NE(log.find("the launcher of host(s) 1 is gone"), std::string::npos) << log;
  EXPECT_EQ(log.find("restart 1/"), std::string::npos) << log;
  EXPECT_EQ(ile::testing::run_shell("pgrep -f 'sleep 60[0]' >/dev/null; echo $?").output, "1\n")
      << "host 1's rank outlived its launcher";
}

TEST(Launch, RefusesAMissingCommandAndAMultiHostRunWithoutAPort) {
  EXPECT_NE(run_ile("launch --nproc 2").status, 0);
  const auto absent = run_ile("launch --nproc 1 -- /nonexistent/trainer --epochs 1");
  EXPECT_NE(absent.status, 0);
  EXPECT_NE(absent.output.find("cannot execute /nonexistent/trainer: No such file or directory"), std::string::npos)
      << absent.output;
  const auto command = run_ile("launch --nproc 1 --nnodes 2 --node_rank 0 --master_addr 10.0.0.1 -- true");
  EXPECT_NE(command.status, 0);
  EXPECT_NE(command.output.find("--master_port"), std::string::npos) << command.output;
}

// Two ranks take the same SGD steps as one, up to float rounding: sharded descriptors and phase-1 features,
// the minibatch split with its gradients all-reduced and its dropout masks drawn whole, re-embedding, test.
// VGG16, which has no BatchNorm: a randomly initialised network with BatchNorm in training mode turns any
// rounding into large differences (1 against 2 threads does too), so SyncBatchNorm is checked on its own in
// tests/dist/test-world.cpp.
// VGG16 (no BatchNorm, so nothing amplifies rounding) inc+d+r on 2 batches; its checkpoints are 546 MB, so only
// the ones compared are written. The 1-rank run is the reference of every test here.
class VggRun : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir("ile-test-dist-vgg");
    const auto single = run_ile(kVggRun + " --checkpoint.every 2 --run.threads 1 --output.dir " + reference().string());
    ASSERT_EQ(single.status, 0) << single.output;
  }
  static void TearDownTestSuite() { delete dir_; }
  static fs::path reference() { return dir_->path() / "one"; }
  // The same run on 2 ranks on loopback, made by the first test that needs it.
  static const fs::path& two_ranks() {
    static const fs::path two = [] {
      const fs::path dir = dir_->path() / "two";
      const auto launched = run_ile("launch --nproc 2 --threads-per-rank 1 -- ile " + kVggRun +
                                    " --checkpoint.every 2 --output.dir " + dir.string());
      EXPECT_EQ(launched.status, 0) << launched.output;
      EXPECT_NE(launched.output.find("[rank 0]"), std::string::npos);
      return dir;
    }();
    return two;
  }

  // `dir`'s results and last checkpoint against the reference: the same clusters of the same views, accuracies
  // within one test image of 100 (float rounding may move a near tie of k-NN), every network tensor within 1e-5
  // of its largest value.
  static void expect_reference_numbers(const fs::path& dir) {
    const nlohmann::json a = read_json(reference() / "results.json"), b = read_json(dir / "results.json");
    ASSERT_EQ(a["steps"].size(), 2U);
    ASSERT_EQ(b["steps"].size(), 2U);
    for (std::size_t i = 0; i < 2; ++i) {
      EXPECT_NEAR(a["steps"][i]["accuracy"].get<double>(), b["steps"][i]["accuracy"].get<double>(), 0.011)
          << "step " << i + 1;
      EXPECT_EQ(a["steps"][i]["clusters"], b["steps"][i]["clusters"]) << "step " << i + 1;
    }
    const ile::io::Checkpoint x = ile::io::read_checkpoint(reference() / "checkpoints" / "step-000002.h5");
    const ile::io::Checkpoint y = ile::io::read_checkpoint(dir / "checkpoints" / "step-000002.h5");
    ASSERT_EQ(x.encoder_tensors.size(), y.encoder_tensors.size());
    double worst = 0;
    std::string worst_name;
    for (std::size_t i = 0; i < x.encoder_tensors.size(); ++i) {
      const at::Tensor& p = x.encoder_tensors[i].second;
      const at::Tensor& q = y.encoder_tensors[i].second;
      if (!p.is_floating_point()) {
        EXPECT_TRUE(p.equal(q)) << x.encoder_tensors[i].first;
        continue;
      }
      const double scale = std::max(1.0, p.abs().max().item<double>());
      const double difference = (p - q).abs().max().item<double>() / scale;
      if (difference > worst) worst = difference, worst_name = x.encoder_tensors[i].first;
    }
    EXPECT_LT(worst, 1e-5) << "largest difference of a network tensor, relative to its largest value: " << worst_name;
    EXPECT_TRUE(x.memory.centroids.isApprox(y.memory.centroids, 1e-4F));
    ASSERT_EQ(x.memory.clusters.size(), y.memory.clusters.size());
    for (std::size_t i = 0; i < x.memory.clusters.size(); ++i) {  // the same clusters of the same views
      EXPECT_EQ(x.memory.clusters[i].label, y.memory.clusters[i].label) << "cluster " << i;
      EXPECT_EQ(x.memory.clusters[i].view_id, y.memory.clusters[i].view_id) << "cluster " << i;
    }
  }

  // The run on 2 ranks under a launcher that restarts it once, with a checkpoint after each batch.
  static pid_t start_restartable_run(const fs::path& out, const fs::path& log,
                                     const std::vector<std::string>& environment = {}) {
    return start_ile("launch --nproc 2 --threads-per-rank 1 --max-restarts 1 --grace 5 -- ile " + kVggRun +
                         " --checkpoint.every 1 --checkpoint.keep 2 --dist.timeout 20 --output.dir " + out.string(),
                     log, environment);
  }

  // The launcher of start_restartable_run, after one of its ranks was killed: it restarts once for `cause`, the
  // restart resumes from step 1's checkpoint, and the run ends with the reference's numbers on 2 ranks.
  static void expect_one_restart(pid_t launcher, const fs::path& log, const fs::path& out, const std::string& cause) {
    const std::optional<int> status = wait_for(launcher, std::chrono::seconds(600));
    ASSERT_TRUE(status.has_value()) << read_text(log);
    const std::string text = read_text(log);
    EXPECT_TRUE(WIFEXITED(*status) && WEXITSTATUS(*status) == 0) << text;
    EXPECT_NE(text.find("launch: restart 1/1: " + cause), std::string::npos) << text;
    EXPECT_EQ(text.find("restart 2/"), std::string::npos) << text;
    EXPECT_NE(text.find("step-000001.h5 after 1 batches"), std::string::npos) << text;  // resumed, not started over
    EXPECT_NE(text.find("after 1 restart(s)"), std::string::npos) << text;
    EXPECT_EQ(read_json(out / "results.json")["runtime"]["ranks"], 2);
    expect_reference_numbers(out);
  }

  static inline const std::string kVggRun =
      "run --data.train_per_class 10 --data.test_per_class 10 --data.classes_per_batch 5 --descriptor.kind vgg16"
      " --encoder.input_size 32 --learner.variant inc+d+r --memory.cap 5 --memory.policy random"
      " --train.head_epochs 1 --train.all_epochs 2 --train.augment true --quiet";
  static inline TempDir* dir_ = nullptr;
};

TEST_F(VggRun, TwoRanksLearnWhatOneRankLearns) {
  const fs::path& two = two_ranks();
  EXPECT_EQ(read_json(reference() / "results.json")["runtime"]["ranks"], 1);
  EXPECT_EQ(read_json(two / "results.json")["runtime"]["ranks"], 2);
  expect_reference_numbers(two);
}

// Two hosts, each a network namespace with one rank pinned to its own core, joined by a veth link that tc tbf
// shapes to 1 Gbit/s (scripts/netns_hosts.sh), each host with its own launcher meeting at host 0's store: the
// same numbers, bit for bit, as the 2-rank run on loopback (only the transport differs), so the 1-rank run's too.
TEST_F(VggRun, TwoHostsAcrossAOneGbitLinkLearnWhatTwoRanksOnLoopbackLearn) {
  const std::string script = std::string(ile::testing::source_dir()) + "/scripts/netns_hosts.sh";
  const std::string name = "ilet" + std::to_string(getpid() % 100000);
  const auto made = ile::testing::run_shell(script + " up " + name + " 1gbit 2>&1");
  if (made.status == 3) GTEST_SKIP() << made.output;
  ASSERT_EQ(made.status, 0) << made.output;
  struct Removal {
    std::string command;
    ~Removal() { ile::testing::run_shell(command); }
  } removal{script + " down " + name};
  const fs::path out = dir_->path() / "two-hosts";
  const auto host = [&](int h) {
    return ile::testing::run_shell(
        script + " exec " + name + " " + std::to_string(h) + " " + std::to_string(h) + " " +
        ile::testing::ile_binary() + " launch --nnodes 2 --node_rank " + std::to_string(h) +
        " --nproc 1 --threads-per-rank 1 --master_addr 10.231.0.1 --master_port 29500 --timeout 60 -- ile " + kVggRun +
        " --checkpoint.every 2 --output.dir " + out.string() + " 2>&1");
  };
  auto other = std::async(std::launch::async, host, 1);
  const auto host0 = host(0);
  const auto host1 = other.get();
  ASSERT_EQ(host0.status, 0) << host0.output;
  ASSERT_EQ(host1.status, 0) << host1.output;
  // The gradients crossed the link: VGG16's 134 M floats each way per SGD step.
  for (int h = 0; h < 2; ++h) {
    const std::string sent = ile::testing::run_shell(script + " sent " + name + " " + std::to_string(h)).output;
    EXPECT_GT(std::stod(sent), 1e9) << "bytes host " << h << " sent through the link: " << sent;
  }
  EXPECT_EQ(read_json(out / "results.json")["runtime"]["ranks"], 2);
  const nlohmann::json loopback = read_json(two_ranks() / "results.json"), linked = read_json(out / "results.json");
  ASSERT_EQ(linked["steps"].size(), 2U);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(loopback["steps"][i]["accuracy"], linked["steps"][i]["accuracy"]) << "step " << i + 1;
    EXPECT_EQ(loopback["steps"][i]["clusters"], linked["steps"][i]["clusters"]) << "step " << i + 1;
  }
  const ile::io::Checkpoint x = ile::io::read_checkpoint(two_ranks() / "checkpoints" / "step-000002.h5");
  const ile::io::Checkpoint y = ile::io::read_checkpoint(out / "checkpoints" / "step-000002.h5");
  ASSERT_EQ(x.encoder_tensors.size(), y.encoder_tensors.size());
  for (std::size_t i = 0; i < x.encoder_tensors.size(); ++i)
    EXPECT_TRUE(x.encoder_tensors[i].second.equal(y.encoder_tensors[i].second)) << x.encoder_tensors[i].first;
  EXPECT_TRUE(x.memory.centroids == y.memory.centroids);
  expect_reference_numbers(out);
}

// kill -9 of rank 1 in the second batch's phase 2: rank 0 fails naming rank 1 and the collective, and the
// 2-rank checkpoint of the first batch resumes on 1 rank to the uninterrupted run's numbers.
TEST_F(VggRun, ARankKilledInPhaseTwoStopsItsPeerAndTheRunResumesOnOneRank) {
  const fs::path killed = dir_->path() / "killed";
  const int port = free_port();
  const std::string run = kVggRun + " --run.threads 1 --dist.timeout 20 --output.dir " + killed.string();
  std::vector<std::string> environment = rank_environment(0, port);
  environment.push_back("SPDLOG_LEVEL=debug");  // logs each phase's start
  fs::create_directories(killed);
  const pid_t rank0 = start_ile(run, dir_->path() / "rank0.log", environment);
  const pid_t rank1 = start_ile(run, dir_->path() / "rank1.log", rank_environment(1, port));
  const std::string phase_two = "step 2/2 phase 2 epoch 1/2: starts";
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(300);
  while (read_text(dir_->path() / "rank0.log").find(phase_two) == std::string::npos &&
         std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  ASSERT_NE(read_text(dir_->path() / "rank0.log").find(phase_two), std::string::npos)
      << read_text(dir_->path() / "rank0.log");
  kill(rank1, SIGKILL);
  waitpid(rank1, nullptr, 0);
  const auto killed_at = std::chrono::steady_clock::now();
  const std::optional<int> status = wait_for(rank0, std::chrono::seconds(90));
  ASSERT_TRUE(status.has_value()) << "rank 0 outlived its dead peer by 90 s";
  EXPECT_LT(std::chrono::steady_clock::now() - killed_at, std::chrono::seconds(20 + 10));  // dist.timeout + 10 s
  EXPECT_TRUE(WIFEXITED(*status) && WEXITSTATUS(*status) != 0);
  const std::string log = read_text(dir_->path() / "rank0.log");
  EXPECT_NE(log.find("dist: all_reduce of gradients failed on rank 0 of 2: rank 1 stopped"), std::string::npos)
      << log;
  EXPECT_FALSE(fs::exists(killed / "results.json"));
  EXPECT_FALSE(fs::exists(killed / "checkpoints" / "step-000002.h5"));

  const auto resumed = run_ile(kVggRun + " --run.threads 1 --resume " + killed.string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  EXPECT_NE(resumed.output.find("after 1 batches"), std::string::npos) << resumed.output;
  EXPECT_EQ(read_json(killed / "results.json")["runtime"]["ranks"], 1);
  expect_reference_numbers(killed);
}

// The self-healing launch (issue 27): kill -9 of rank 1 as rank 0 starts phase 2 of step 2. The launcher stops
// rank 0, starts both again, and the run resumes from step 1's checkpoint to the uninterrupted run's numbers.
TEST_F(VggRun, ALaunchRestartsTheWorldWhenARankIsKilledAndEndsWithTheSameNumbers) {
  const fs::path out = dir_->path() / "restarted";
  const fs::path log = dir_->path() / "restarted.log";
  const pid_t launcher = start_restartable_run(out, log, {"SPDLOG_LEVEL=debug"});  // rank 0 logs each phase's start
  ASSERT_TRUE(wait_for_log(log, [](const std::string& text) {
    return text.find("[rank 0] ") != std::string::npos && text.find("step 2/2 phase 2 epoch 1/2: starts") != std::string::npos;
  })) << read_text(log);
  const pid_t rank1 = child_with(launcher, "RANK=1");
  ASSERT_GT(rank1, 0);
  // Rank 1 may reach phase 2 a moment after rank 0: kill it once its own position says so.
  const fs::path position = environment_of(rank1, "ILE_LAUNCH_POSITION_FILE");
  ASSERT_FALSE(position.empty());
  ASSERT_TRUE(wait_for_log(position, [](const std::string& text) {
    return text.find("phase 2 of step 2/2") != std::string::npos;
  })) << read_text(position);
  kill(-rank1, SIGKILL);  // the rank's process group, as a dead host takes everything
  expect_one_restart(launcher, log, out, "rank 1 killed by signal 9 (SIGKILL) in phase 2 of step 2/2");
}

// Killed while rank 0 writes step 2's checkpoint: checkpoints are written whole under a temporary name and
// renamed, so the restart finds the temporary, removes it and resumes from step 1's.
TEST_F(VggRun, ALaunchKilledDuringACheckpointWriteResumesFromTheCheckpointBefore) {
  const fs::path out = dir_->path() / "killed-writing";
  const fs::path log = dir_->path() / "killed-writing.log";
  const pid_t launcher = start_restartable_run(out, log);
  const fs::path checkpoints = out / "checkpoints";
  const auto writing_step_two = [&] {
    std::error_code error;
    if (!fs::exists(checkpoints / "step-000001.h5", error)) return false;
    for (const fs::directory_entry& entry : fs::directory_iterator(checkpoints, error))
      if (entry.path().filename().string().find("step-000002.h5.tmp.") != std::string::npos) return true;
    return false;
  };
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(300);
  while (!writing_step_two() && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  ASSERT_TRUE(writing_step_two()) << read_text(log);
  const pid_t rank0 = child_with(launcher, "RANK=0");
  ASSERT_GT(rank0, 0);
  kill(-rank0, SIGKILL);
  expect_one_restart(launcher, log, out, "rank 0 killed by signal 9 (SIGKILL) in the checkpoint of step 2/2");
}

// Also the BatchNorm setting, a training key: two ranks that differed only in it used to abort in Gloo.
TEST(DataParallel, ARankWithAnotherConfigIsRefusedOnEveryRankNamingTheKeys) {
  TempDir dir("ile-test-dist");
  const int port = free_port();
  const std::string run = kRun + " --dist.timeout 60 --output.dir " + dir.path().string();
  const pid_t rank0 = start_ile(run, dir.path() / "rank0.log", rank_environment(0, port));
  std::string other = run + " --train.sync_batchnorm false";
  other.replace(other.find("--memory.cap 10"), 15, "--memory.cap 9");
  const pid_t rank1 = start_ile(other, dir.path() / "rank1.log", rank_environment(1, port));
  for (const pid_t pid : {rank0, rank1}) {
    const std::optional<int> status = wait_for(pid, std::chrono::seconds(60));
    ASSERT_TRUE(status.has_value()) << "a rank hung";
    EXPECT_TRUE(WIFEXITED(*status) && WEXITSTATUS(*status) != 0);
  }
  for (const char* log : {"rank0.log", "rank1.log"}) {
    const std::string text = read_text(dir.path() / log);
    EXPECT_NE(text.find("rank 1:"), std::string::npos) << text;
    EXPECT_NE(text.find("memory.cap: 10 -> 9"), std::string::npos) << text;
    EXPECT_NE(text.find("train.sync_batchnorm: true -> false"), std::string::npos) << text;
  }
  EXPECT_FALSE(fs::exists(dir.path() / "results.json"));
}

// Issue 30's NaN: 900 stored views in minibatches of 32 leave a last one of 4, which two ranks used to split
// into slices of 2; each slice's BatchNorm then normalised every channel of the 1x1 maps over two values, the
// gradient norm jumped from about 1e2 to 2e7 and the weights diverged. Now no BatchNorm normalises over fewer
// than 4 views, and a non-finite value would stop the run naming where.
TEST(DataParallel, ATwoRankRunWhoseLastMinibatchIsSmallStaysFinite) {
  TempDir dir("ile-test-dist");
  const auto command = run_ile("launch --nproc 2 --threads-per-rank 1 -- " + ile::testing::ile_binary() +
                               " run --data.train_per_class 150 --data.test_per_class 5 --data.classes_per_batch 6"
                               " --descriptor.kind mobilenet_v2 --encoder.input_size 32 --learner.variant inc+r"
                               " --train.head_epochs 1 --train.all_epochs 3 --quiet --output.dir " +
                               (dir.path() / "run").string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(read_json(dir.path() / "run" / "results.json")["steps"].size(), 2u);
}

// How far `other`'s encoder is from `reference`'s, relative to how far `reference` moved from `start` in training:
// the root of the summed squared differences of every floating-point tensor but the head's, over the same sum of
// the training update.
double difference_relative_to_update(const fs::path& reference, const fs::path& other, const fs::path& start) {
  const ile::io::Checkpoint x = ile::io::read_checkpoint(reference), y = ile::io::read_checkpoint(other),
                            x0 = ile::io::read_checkpoint(start);
  EXPECT_EQ(x.encoder_tensors.size(), y.encoder_tensors.size());
  EXPECT_EQ(x.encoder_tensors.size(), x0.encoder_tensors.size());
  double difference = 0, update = 0;
  for (std::size_t i = 0; i < x.encoder_tensors.size(); ++i) {
    const auto& [name, p] = x.encoder_tensors[i];
    if (!p.is_floating_point() || name.rfind("classifier", 0) == 0) continue;
    difference += (y.encoder_tensors[i].second - p).pow(2).sum().item<double>();
    update += (p - x0.encoder_tensors[i].second).pow(2).sum().item<double>();
  }
  return std::sqrt(difference / update);
}

// MobileNetV2 at 64 px with the default settings (SyncBatchNorm on): 2 ranks x 1 thread train as 1 rank x 1 thread,
// compared after the first phase-2 epoch (one SGD step on a 55-view batch, uneven slices of 28 and 27). A randomly
// initialised network with BatchNorm in training turns float rounding into large differences at once: 1 rank on
// 2 threads instead of 1 already moves the encoder by about 3e-4 of that step's update (more after a head epoch or
// a second step). That is the yardstick: 2 ranks differ from 1 rank no more than 2 threads do (with a margin of 3),
// and per-rank BatchNorm, another computation, differs far more (it measured about 0.1).
TEST(DataParallel, MobileNetV2OnTwoRanksTrainsItsFirstEpochAsOneRankByDefault) {
  TempDir dir("ile-test-dist");
  const std::string run = "run --data.train_per_class 11 --data.test_per_class 5 --data.classes_per_batch 5"
                          " --descriptor.kind mobilenet_v2 --encoder.input_size 64 --memory.cap 11"
                          " --train.head_epochs 0 --train.all_epochs 1 --train.batch_size 64 --checkpoint.every 1"
                          " --checkpoint.keep 2 --quiet";
  const std::string launch = "launch --nproc 2 --threads-per-rank 1 -- " + ile::testing::ile_binary() + " ";
  const std::vector<std::pair<std::string, std::string>> runs = {
      {"start", run + " --learner.variant inc+d --run.threads 1"},  // the same initial encoder, not trained
      {"one", run + " --learner.variant inc+d+r --run.threads 1"},
      {"threads", run + " --learner.variant inc+d+r --run.threads 2"},
      {"two", launch + run + " --learner.variant inc+d+r"},
      {"per_rank", launch + run + " --learner.variant inc+d+r --train.sync_batchnorm false"}};
  for (const auto& [name, command] : runs) {
    const auto ran = run_ile(command + " --output.dir " + (dir.path() / name).string());
    ASSERT_EQ(ran.status, 0) << name << ": " << ran.output;
  }
  const auto first_step = [&](const std::string& name) { return dir.path() / name / "checkpoints" / "step-000001.h5"; };
  const double threads = difference_relative_to_update(first_step("one"), first_step("threads"), first_step("start"));
  const double two = difference_relative_to_update(first_step("one"), first_step("two"), first_step("start"));
  const double per_rank = difference_relative_to_update(first_step("one"), first_step("per_rank"), first_step("start"));
  std::printf("difference from 1 rank x 1 thread, relative to its update: 2 threads %.2g, 2 ranks %.2g, 2 ranks with "
              "per-rank BatchNorm %.2g\n", threads, two, per_rank);
  EXPECT_LT(threads, 1e-2) << "the yardstick itself";
  EXPECT_LT(two, 3 * threads);
  EXPECT_GT(per_rank, 30 * threads);
}

// A small ablation; its +r jobs take a few seconds on one thread with `kAblationEpochs`.
const std::string kAblation =
    "ablate --data.train_per_class 12 --data.test_per_class 6 --data.classes_per_batch 5 --descriptor.kind mobilenet_v2"
    " --encoder.input_size 32 --memory.cap 5 --train.head_epochs 1 --quiet";
const std::string kAblationEpochs = " --train.all_epochs 2";

// ablation.csv (or forgetting.csv) without its columns of seconds and memory use, which differ from run to run.
std::vector<std::string> ablation_numbers(const fs::path& csv) {
  std::vector<std::string> rows;
  std::istringstream lines(read_text(csv));
  for (std::string line; std::getline(lines, line);) {
    std::vector<std::string> cells;
    std::istringstream fields(line);
    for (std::string cell; std::getline(fields, cell, ',');) cells.push_back(cell);
    // variant, runs, accuracy, std, forgetting, forgetting_std, bwt, bwt_std | train_seconds, test_seconds |
    // stored_mb, network_mb | peak_rss_mb
    if (cells.size() < 12) return {"short row: " + line};
    std::string row;
    for (std::size_t i : {0, 1, 2, 3, 4, 5, 6, 7, 10, 11}) row += cells[i] + ",";
    rows.push_back(row);
  }
  return rows;
}

TEST(Jobs, AnAblationSharedByTwoRanksWritesTheNumbersOfOneProcess) {
  TempDir dir("ile-test-dist");
  const std::string ablation = kAblation + kAblationEpochs + " --variants off,inc,inc+d,inc+r";
  const auto single = run_ile(ablation + " --run.threads 1 --output.dir " + (dir.path() / "one").string());
  ASSERT_EQ(single.status, 0) << single.output;
  const auto shared = run_ile("launch --nproc 2 --threads-per-rank 1 -- ile " + ablation +
                              " --dist.mode jobs --output.dir " + (dir.path() / "two").string());
  ASSERT_EQ(shared.status, 0) << shared.output;
  // Both ranks ran jobs.
  EXPECT_NE(shared.output.find("[rank 0] "), std::string::npos);
  EXPECT_NE(shared.output.find("[rank 1] "), std::string::npos);
  EXPECT_NE(shared.output.find("job 4/4"), std::string::npos) << shared.output;
  const std::vector<std::string> one = ablation_numbers(dir.path() / "one" / "ablation.csv");
  ASSERT_EQ(one.size(), 5U);  // the header and 4 variants
  EXPECT_EQ(ablation_numbers(dir.path() / "two" / "ablation.csv"), one);
  for (const char* variant : {"off", "inc", "inc+d", "inc+r"})
    EXPECT_TRUE(fs::exists(dir.path() / "two" / variant / "results.json")) << variant;
}

// The forgetting probes are a plan of jobs like any other protocol: jobs mode comes with the runner.
TEST(Jobs, ForgettingProbesSharedByTwoRanksGiveTheReportOfOneProcess) {
  TempDir dir("ile-test-dist");
  std::string forgetting = kAblation + kAblationEpochs + " --train.offline_epochs 1";
  forgetting.replace(0, std::string("ablate").size(), "forgetting");
  const auto single = run_ile(forgetting + " --run.threads 1 --output.dir " + (dir.path() / "one").string());
  ASSERT_EQ(single.status, 0) << single.output;
  const auto shared = run_ile("launch --nproc 2 --threads-per-rank 1 -- ile " + forgetting +
                              " --dist.mode jobs --output.dir " + (dir.path() / "two").string());
  ASSERT_EQ(shared.status, 0) << shared.output;
  EXPECT_NE(shared.output.find("[rank 1] "), std::string::npos);
  EXPECT_NE(shared.output.find("job 3/3"), std::string::npos) << shared.output;
  const std::vector<std::string> one = ablation_numbers(dir.path() / "one" / "forgetting.csv");
  ASSERT_EQ(one.size(), 4U);  // the header and the three probes
  EXPECT_EQ(ablation_numbers(dir.path() / "two" / "forgetting.csv"), one);
}

TEST(Jobs, MhriFoldsSharedByTwoRanksGiveTheReportOfOneProcess) {
  TempDir dir("ile-test-dist");
  const fs::path root = dir.path() / "mhri";
  cv::RNG noise(7);
  for (const std::string user : {"user1", "user2", "user3", "user4"})
    for (int label = 0; label < 3; ++label)
      for (int i = 0; i < 4; ++i) {
        const fs::path folder = root / user / ("object" + std::to_string(label));
        fs::create_directories(folder);
        cv::Mat image(16, 16, CV_8UC3, cv::Scalar(60 + 60 * label, 120, 180 - 50 * label));
        cv::Mat jitter(16, 16, CV_8UC3);
        noise.fill(jitter, cv::RNG::UNIFORM, 0, 90);
        cv::imwrite((folder / (std::to_string(i) + ".png")).string(), image + jitter);
      }
  const std::string mhri = "bench mhri --root " + root.string() +
                           " --descriptor.kind hc_rgb --learner.variant inc+d --memory.cap 2 --seeds 2 --quiet";
  const auto single = run_ile(mhri + " --output.dir " + (dir.path() / "one").string());
  ASSERT_EQ(single.status, 0) << single.output;
  const auto shared = run_ile("launch --nproc 2 --threads-per-rank 1 -- ile " + mhri +
                              " --dist.mode jobs --output.dir " + (dir.path() / "two").string());
  ASSERT_EQ(shared.status, 0) << shared.output;
  const nlohmann::json one = read_json(dir.path() / "one" / "mhri.json");
  const nlohmann::json two = read_json(dir.path() / "two" / "mhri.json");
  ASSERT_EQ(one["folds"].size(), 8U);  // 4 users x 2 seeds
  EXPECT_EQ(two["folds"], one["folds"]);
  EXPECT_EQ(two["accuracy_mean"], one["accuracy_mean"]);
  EXPECT_TRUE(fs::exists(dir.path() / "two" / "mhri.md"));
  EXPECT_TRUE(fs::exists(dir.path() / "two" / "fold-user3" / "seed-1" / "results.json"));
}

TEST(Jobs, Core50RunsSharedByTwoRanksGiveTheNumbersOfOneProcess) {
  TempDir dir("ile-test-dist");
  const fs::path root = dir.path() / "synth";
  const auto synth = ile::testing::make_synthetic_core50(root, true);
  ASSERT_EQ(synth.status, 0) << synth.output;
  const std::string runs = "run --data.source core50 --data.root " + root.string() + " --data.filelists " +
                           (root / "batches_filelists").string() +
                           " --data.scenario nicv2_4 --data.run 0-1 --seeds 2 --descriptor.kind hc_rgb"
                           " --memory.cap 4 --learner.variant inc+d --quiet";
  const auto single = run_ile(runs + " --output.dir " + (dir.path() / "one").string());
  ASSERT_EQ(single.status, 0) << single.output;
  const auto shared = run_ile("launch --nproc 2 --threads-per-rank 1 -- ile " + runs +
                              " --dist.mode jobs --output.dir " + (dir.path() / "two").string());
  ASSERT_EQ(shared.status, 0) << shared.output;
  // Each job is logged once, by the rank that runs it.
  EXPECT_TRUE(std::regex_search(shared.output, std::regex(R"(\[rank [01]\][^\n]*repetition 4/4: run 1 seed 1)")))
      << shared.output;
  const std::vector<std::string> one = ablation_numbers(dir.path() / "one" / "runs.csv");
  ASSERT_EQ(one.size(), 2U) << "the header and one row of 4 repetitions";
  EXPECT_EQ(one[1].substr(0, 8), "inc+d,4,");
  EXPECT_EQ(ablation_numbers(dir.path() / "two" / "runs.csv"), one);
  for (const char* run : {"run-0", "run-1"})
    for (const char* seed : {"seed-0", "seed-1"}) {
      const nlohmann::json a = read_json(dir.path() / "one" / run / seed / "results.json");
      const nlohmann::json b = read_json(dir.path() / "two" / run / seed / "results.json");
      ASSERT_EQ(a["steps"].size(), 4U);
      ASSERT_EQ(b["steps"].size(), 4U);
      for (std::size_t i = 0; i < 4; ++i) {
        EXPECT_EQ(a["steps"][i]["accuracy"], b["steps"][i]["accuracy"]) << run << "/" << seed << " step " << i + 1;
        EXPECT_EQ(a["steps"][i]["clusters"], b["steps"][i]["clusters"]) << run << "/" << seed << " step " << i + 1;
      }
    }
}

TEST(Jobs, RanksThatShareTheWorkInDifferentWaysAreRefused) {
  TempDir dir("ile-test-dist");
  const int port = free_port();
  const std::string ablation =
      kAblation + kAblationEpochs + " --variants inc --dist.timeout 30 --output.dir " + dir.path().string();
  const pid_t rank0 = start_ile(ablation + " --dist.mode jobs", dir.path() / "rank0.log", rank_environment(0, port));
  const pid_t rank1 = start_ile(ablation + " --dist.mode data", dir.path() / "rank1.log", rank_environment(1, port));
  for (const pid_t pid : {rank0, rank1}) {
    const std::optional<int> status = wait_for(pid, std::chrono::seconds(40));
    ASSERT_TRUE(status.has_value()) << "a rank hung";
    EXPECT_TRUE(WIFEXITED(*status) && WEXITSTATUS(*status) != 0);
  }
  for (const char* log : {"rank0.log", "rank1.log"}) {
    const std::string text = read_text(dir.path() / log);
    EXPECT_NE(text.find("dist.mode: \"jobs\" -> \"data\""), std::string::npos) << text;
  }
}

TEST(Jobs, ARankThatDiesDuringItsJobStopsRankZeroNamingIt) {
  TempDir dir("ile-test-dist");
  const int port = free_port();
  const std::string ablation = kAblation + " --variants inc+r,inc+d+r --train.all_epochs 6 --dist.mode jobs"
                               " --dist.timeout 5 --output.dir " + dir.path().string();
  const pid_t rank0 = start_ile(ablation, dir.path() / "rank0.log", rank_environment(0, port));
  const pid_t rank1 = start_ile(ablation, dir.path() / "rank1.log", rank_environment(1, port));
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (read_text(dir.path() / "rank1.log").find("job ") == std::string::npos &&
         std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  const std::string started = read_text(dir.path() / "rank1.log");
  ASSERT_NE(started.find("job "), std::string::npos) << started << read_text(dir.path() / "rank0.log");
  kill(rank1, SIGKILL);
  waitpid(rank1, nullptr, 0);
  const auto killed = std::chrono::steady_clock::now();
  const std::optional<int> status = wait_for(rank0, std::chrono::seconds(60));
  ASSERT_TRUE(status.has_value()) << "rank 0 outlived its dead peer by 60 s";
  EXPECT_LT(std::chrono::steady_clock::now() - killed, std::chrono::seconds(5 + 10 + 10));  // timeout + its job
  EXPECT_TRUE(WIFEXITED(*status) && WEXITSTATUS(*status) != 0);
  const std::string log = read_text(dir.path() / "rank0.log");
  EXPECT_NE(log.find("rank 1 has been silent"), std::string::npos) << log;
  EXPECT_FALSE(fs::exists(dir.path() / "ablation.md"));
}

// `auto` takes the cores other processes leave: beside one busy process, one core fewer than the machine has.
// (This test runs alone: nothing else loads the machine.)
TEST(SharedCpu, ThreadsAutoLeaveTheCoreABusyProcessTakes) {
  const int cores = static_cast<int>(std::thread::hardware_concurrency());
  TempDir dir("ile-test-dist");
  const pid_t busy = fork();
  if (busy == 0) {
    for (volatile unsigned spin = 0;; spin = spin + 1) {
    }
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // counted as busy from the first look
  const auto command = run_ile(kRun + " --run.threads auto --output.dir " + dir.path().string());
  kill(busy, SIGKILL);
  waitpid(busy, nullptr, 0);
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("(auto: following the load)"), std::string::npos) << command.output;
  const nlohmann::json runtime = read_json(dir.path() / "results.json")["runtime"];
  EXPECT_TRUE(runtime["threads_follow_load"].get<bool>());
  EXPECT_EQ(runtime["threads"].get<int>(), std::max(1, cores - 1)) << command.output;
  // The same run with a fixed count records it, and says nothing of following.
  const auto fixed = run_ile(kRun + " --run.threads 1 --overwrite --output.dir " + dir.path().string());
  ASSERT_EQ(fixed.status, 0) << fixed.output;
  const nlohmann::json fixed_runtime = read_json(dir.path() / "results.json")["runtime"];
  EXPECT_FALSE(fixed_runtime["threads_follow_load"].get<bool>());
  EXPECT_EQ(fixed_runtime["threads"].get<int>(), 1);
  EXPECT_NE(run_ile(kRun + " --run.threads -1 --output.dir " + dir.path().string()).status, 0);
}

}  // namespace
