// End to end: determinism, and exact resume after SIGKILL at several points of a run (during finetuning,
// during a checkpoint write, during a resumed run).
#include "cli/ile_command.h"
#include "ile/io/checkpoint.h"
#include "ile/data/temp_dir.h"

#include <gtest/gtest.h>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <functional>
#include <cstdlib>
#include <optional>
#include <fstream>
#include <sstream>
#include <thread>

namespace {

namespace fs = std::filesystem;
using ile::testing::read_json;
using ile::testing::read_text;
using ile::testing::run_ile;
using ile::testing::start_ile;
using ile::TempDir;

const std::string kRun = ile::testing::kSmallFinetuningRun + " --checkpoint.keep 3";

// Polls every `interval` until `ready()`, then SIGKILLs `pid` (or calls `kill_instead`, and waits for `pid` to
// end with exit status 0); returns false if the process ended first. Polling takes CPU from the run: short
// intervals only for short windows.
template <typename Ready>
bool kill_when(pid_t pid, Ready&& ready, std::chrono::microseconds interval = std::chrono::milliseconds(5),
               const std::function<void()>& kill_instead = {}) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  while (std::chrono::steady_clock::now() < deadline) {
    if (ready()) {
      if (kill_instead) kill_instead();
      else kill(pid, SIGKILL);
      int status = 0;
      waitpid(pid, &status, 0);
      if (kill_instead) return WIFEXITED(status) && WEXITSTATUS(status) == 0;
      return WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL;
    }
    int status = 0;
    if (waitpid(pid, &status, WNOHANG) == pid) return false;
    std::this_thread::sleep_for(interval);
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
  return false;
}

bool has_temporary(const fs::path& dir) {
  std::error_code error;
  if (!fs::is_directory(dir, error)) return false;
  for (const fs::directory_entry& entry : fs::directory_iterator(dir, error))
    if (entry.path().filename().string().find(".tmp.") != std::string::npos) return true;
  return false;
}

// results.json without what may differ between equal runs: timings, memory peaks, the output folder.
nlohmann::json numbers(nlohmann::json results) {
  for (nlohmann::json& step : results["steps"]) step.erase("seconds");
  for (const char* key : {"seconds", "train_seconds", "test_seconds"}) results["final"].erase(key);
  results.erase("memory");
  results.erase("runtime");
  results["config"].erase("output");
  return results;
}

void expect_same_memory(const fs::path& a, const fs::path& b) {
  const ile::io::Checkpoint x = ile::io::read_checkpoint(a);
  const ile::io::Checkpoint y = ile::io::read_checkpoint(b);
  ASSERT_EQ(x.memory.clusters.size(), y.memory.clusters.size());
  for (std::size_t i = 0; i < x.memory.clusters.size(); ++i) {
    EXPECT_EQ(x.memory.clusters[i].label, y.memory.clusters[i].label);
    EXPECT_EQ(x.memory.clusters[i].score, y.memory.clusters[i].score);
    EXPECT_EQ(x.memory.clusters[i].view_id, y.memory.clusters[i].view_id);
    EXPECT_EQ(x.memory.clusters[i].order, y.memory.clusters[i].order);
  }
  EXPECT_TRUE(x.memory.centroids == y.memory.centroids) << "centroids differ";
  EXPECT_EQ(x.memory.random_state, y.memory.random_state);
  ASSERT_EQ(x.encoder_tensors.size(), y.encoder_tensors.size());
  for (std::size_t i = 0; i < x.encoder_tensors.size(); ++i)
    EXPECT_TRUE(x.encoder_tensors[i].second.equal(y.encoder_tensors[i].second)) << x.encoder_tensors[i].first;
}

class Resume : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    reference_ = new TempDir("ile-test-resume-reference");
    const auto command = run_ile(kRun + " --output.dir " + reference_->path().string());
    ASSERT_EQ(command.status, 0) << command.output;
  }
  static void TearDownTestSuite() { delete reference_; }
  static fs::path reference() { return reference_->path(); }

  void expect_like_reference(const fs::path& out) {
    ASSERT_TRUE(fs::exists(out / "results.json"));
    EXPECT_EQ(numbers(read_json(out / "results.json")), numbers(read_json(reference() / "results.json")));
    expect_same_memory(out / "checkpoints" / "step-000005.h5", reference() / "checkpoints" / "step-000005.h5");
  }

  static TempDir* reference_;
  TempDir dir_{"ile-test-resume"};
};

TempDir* Resume::reference_ = nullptr;

TEST_F(Resume, TheSameConfigAndSeedGiveTheSameNumbers) {
  const auto command = run_ile(kRun + " --output.dir " + dir_.path().string());
  ASSERT_EQ(command.status, 0) << command.output;
  expect_like_reference(dir_.path());
}

// The allocator settings only buy speed (issue 7): glibc's defaults must give the same numbers and memory.
TEST_F(Resume, GlibcAllocatorDefaultsGiveTheSameNumbers) {
  setenv("ILE_MALLOC", "default", 1);
  const auto command = run_ile(kRun + " --output.dir " + dir_.path().string());
  unsetenv("ILE_MALLOC");
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_EQ(read_json(dir_.path() / "results.json")["runtime"]["allocator"], "glibc malloc defaults (ILE_MALLOC=default)");
  EXPECT_NE(read_json(reference() / "results.json")["runtime"]["allocator"], "glibc malloc defaults (ILE_MALLOC=default)");
  expect_like_reference(dir_.path());
}

// encoder.optimize_inference changes embeddings by rounding only, and its graph is rebuilt after every
// finetuning: the final memory has the same clusters, with centroids within rounding of the eager ones (a graph
// left on the weights before finetuning would be far off).
TEST_F(Resume, TheOptimisedInferenceGraphFollowsTheFinetunedWeights) {
  const auto command = run_ile(kRun + " --encoder.optimize_inference true --output.dir " + dir_.path().string());
  ASSERT_EQ(command.status, 0) << command.output;
  EXPECT_NE(command.output.find("optimised for inference"), std::string::npos) << command.output;
  const ile::io::Checkpoint optimised = ile::io::read_checkpoint(dir_.path() / "checkpoints" / "step-000005.h5");
  const ile::io::Checkpoint eager = ile::io::read_checkpoint(reference() / "checkpoints" / "step-000005.h5");
  ASSERT_EQ(optimised.memory.clusters.size(), eager.memory.clusters.size());
  for (std::size_t i = 0; i < eager.memory.clusters.size(); ++i) {
    EXPECT_EQ(optimised.memory.clusters[i].label, eager.memory.clusters[i].label);
    EXPECT_EQ(optimised.memory.clusters[i].view_id, eager.memory.clusters[i].view_id);
  }
  ASSERT_EQ(optimised.memory.centroids.rows(), eager.memory.centroids.rows());
  EXPECT_LT((optimised.memory.centroids - eager.memory.centroids).cwiseAbs().maxCoeff(), 1e-3);
  for (std::size_t i = 0; i < eager.encoder_tensors.size(); ++i)  // training itself is untouched
    EXPECT_TRUE(optimised.encoder_tensors[i].second.equal(eager.encoder_tensors[i].second)) << eager.encoder_tensors[i].first;
}

TEST_F(Resume, AfterSigkillDuringFinetuning) {
  const fs::path log = dir_.path() / "log.txt";
  const pid_t pid = start_ile(kRun + " --output.dir " + dir_.path().string(), log);
  // The third batch is being finetuned once the second checkpoint is announced and a moment has passed.
  std::optional<std::chrono::steady_clock::time_point> seen;
  ASSERT_TRUE(kill_when(pid, [&] {
    if (!seen && read_text(log).find("step-000002.h5") != std::string::npos) seen = std::chrono::steady_clock::now();
    return seen && std::chrono::steady_clock::now() - *seen > std::chrono::milliseconds(150);
  })) << read_text(log);
  EXPECT_FALSE(fs::exists(dir_.path() / "results.json"));
  const auto resumed = run_ile(kRun + " --resume " + dir_.path().string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  EXPECT_NE(resumed.output.find("resuming from"), std::string::npos) << resumed.output;
  expect_like_reference(dir_.path());
}

TEST_F(Resume, AfterSigkillDuringACheckpointWrite) {
  const fs::path log = dir_.path() / "log.txt";
  const pid_t pid = start_ile(kRun + " --output.dir " + dir_.path().string(), log);
  const fs::path checkpoints = dir_.path() / "checkpoints";
  // Killed while the first checkpoint after batch 1 that is being written exists only as a temporary file.
  ASSERT_TRUE(kill_when(
      pid, [&] { return has_temporary(checkpoints) && fs::exists(checkpoints / "step-000001.h5"); },
      std::chrono::microseconds(200)))
      << read_text(log);
  EXPECT_TRUE(has_temporary(checkpoints));
  const auto resumed = run_ile(kRun + " --resume " + dir_.path().string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  EXPECT_FALSE(has_temporary(checkpoints));
  expect_like_reference(dir_.path());
}

TEST_F(Resume, AfterSigkillOfAResumedRun) {
  const fs::path log = dir_.path() / "log.txt";
  pid_t pid = start_ile(kRun + " --output.dir " + dir_.path().string(), log);
  ASSERT_TRUE(kill_when(pid, [&] { return read_text(log).find("step-000001.h5") != std::string::npos; }));
  pid = start_ile(kRun + " --resume " + dir_.path().string(), log);
  ASSERT_TRUE(kill_when(pid, [&] { return read_text(log).find("step-000003.h5") != std::string::npos; }))
      << read_text(log);
  const auto resumed = run_ile(kRun + " --resume " + dir_.path().string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  expect_like_reference(dir_.path());
}

// `ile run --max-restarts 1` runs its worker under a supervising parent: kill -9 of the worker after the second
// checkpoint, and the parent starts it again, which resumes by itself to the uninterrupted numbers.
TEST_F(Resume, ASupervisedRunResumesByItselfWhenItsWorkerIsKilled) {
  const fs::path log = dir_.path() / "log.txt";
  const pid_t parent = start_ile(kRun + " --max-restarts 1 --output.dir " + dir_.path().string(), log);
  pid_t worker = -1;
  ASSERT_TRUE(kill_when(parent, [&] {
    if (read_text(log).find("step-000002.h5") == std::string::npos) return false;
    worker = ile::testing::child_with(parent, "TORCHELASTIC_RESTART_COUNT=0");
    return worker > 0;
  }, std::chrono::milliseconds(5), [&] { kill(-worker, SIGKILL); })) << read_text(log);
  const std::string text = read_text(log);
  EXPECT_NE(text.find("launch: restart 1/1: rank 0 killed by signal 9 (SIGKILL) in "), std::string::npos) << text;
  EXPECT_NE(text.find("resuming from"), std::string::npos) << text;
  EXPECT_EQ(text.find("[rank 0]"), std::string::npos) << "one process: its lines are not prefixed\n" << text;
  expect_like_reference(dir_.path());
}

// The variables torchrun's elastic agent sets, without a launcher: a worker restarted by the launch that started
// the folder (TORCHELASTIC_RUN_ID, recorded in .ile-launch) resumes it by itself; one of another launch is refused
// as any new run in an earlier run's folder is.
TEST_F(Resume, ARestartedWorkerResumesOnlyWhatItsLaunchStarted) {
  const fs::path log = dir_.path() / "log.txt";
  const std::vector<std::string> first = {"TORCHELASTIC_RESTART_COUNT=0", "TORCHELASTIC_RUN_ID=launch-a"};
  const pid_t pid = start_ile(kRun + " --output.dir " + dir_.path().string(), log, first);
  ASSERT_TRUE(kill_when(pid, [&] { return read_text(log).find("step-000002.h5") != std::string::npos; }))
      << read_text(log);
  EXPECT_EQ(read_text(dir_.path() / ".ile-launch"), "launch-a\n");
  const auto other = run_ile(kRun + " --output.dir " + dir_.path().string(),
                             "TORCHELASTIC_RESTART_COUNT=1 TORCHELASTIC_RUN_ID=launch-b");
  EXPECT_NE(other.status, 0) << other.output;
  EXPECT_NE(other.output.find("holds an earlier run"), std::string::npos) << other.output;
  const auto restarted = run_ile(kRun + " --output.dir " + dir_.path().string(),
                                 "TORCHELASTIC_RESTART_COUNT=1 TORCHELASTIC_RUN_ID=launch-a");
  ASSERT_EQ(restarted.status, 0) << restarted.output;
  EXPECT_NE(restarted.output.find("resuming from"), std::string::npos) << restarted.output;
  expect_like_reference(dir_.path());
}

TEST_F(Resume, ACorruptNewestCheckpointIsSkippedForThePreviousOne) {
  const fs::path out = dir_.path();
  fs::copy(reference(), out, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  fs::remove(out / "results.json");
  // Flip bytes in the middle of the newest checkpoint: a checksum catches it.
  const fs::path newest = out / "checkpoints" / "step-000005.h5";
  {
    std::fstream file(newest, std::ios::in | std::ios::out | std::ios::binary);
    file.seekp(static_cast<std::streamoff>(fs::file_size(newest) / 2));
    file.write("corrupt!", 8);
  }
  const auto resumed = run_ile(kRun + " --resume " + out.string());
  ASSERT_EQ(resumed.status, 0) << resumed.output;
  EXPECT_NE(resumed.output.find("skipping checkpoint " + newest.string()), std::string::npos) << resumed.output;
  EXPECT_NE(resumed.output.find("step-000004.h5 after 4 batches"), std::string::npos) << resumed.output;
  expect_like_reference(out);
}

TEST_F(Resume, ADifferentConfigIsRefusedByName) {
  fs::copy(reference(), dir_.path(), fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  const auto refused = run_ile(kRun + " --memory.k 3 --resume " + dir_.path().string());
  EXPECT_NE(refused.status, 0);
  EXPECT_NE(refused.output.find("memory.k: 5 -> 3"), std::string::npos) << refused.output;
  const auto nothing = run_ile(kRun + " --resume " + (dir_.path() / "absent").string());
  EXPECT_NE(nothing.status, 0);
  EXPECT_NE(nothing.output.find("no valid checkpoint"), std::string::npos) << nothing.output;
}

}  // namespace
