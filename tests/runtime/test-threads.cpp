// The thread policy every caller gets: a fixed count is kept whatever the load (OpenMP's threads then wait by
// short spins); `auto` takes the cores other processes leave idle and follows them as they change. Run alone: the
// test makes the load it measures.
#include "ile/runtime/threads.h"
#include "ile/runtime/cores.h"

#include <ATen/Parallel.h>
#include <gtest/gtest.h>

#include <sched.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iterator>
#include <functional>
#include <set>
#include <string>
#include <stdexcept>
#include <thread>

namespace {

using ile::runtime::adapt_threads;
using ile::runtime::cores_to_keep;
using ile::runtime::configure_threads;
using ile::runtime::fastest_threads;
using ile::runtime::limit_auto_threads;
using ile::runtime::threads_summary;
using ile::runtime::kAutoThreads;
using ile::runtime::kMostThreads;
using ile::runtime::threads_follow_load;
using ile::runtime::openmp_wait_summary;
using ile::runtime::openmp_waits_briefly;
namespace fs = std::filesystem;

// A process that keeps one core busy until it is destroyed.
class BusyProcess {
 public:
  BusyProcess() : pid_(fork()) {
    if (pid_ == 0)
      for (volatile unsigned spin = 0;; spin = spin + 1) {
      }
    std::this_thread::sleep_for(std::chrono::milliseconds(300));  // busy from the first look
  }
  ~BusyProcess() {
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
  }

 private:
  pid_t pid_;
};

const int kCores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));

TEST(Threads, AFixedCountIsKeptWhateverTheLoad) {
  const BusyProcess busy;
  EXPECT_EQ(configure_threads(3), 3);
  EXPECT_FALSE(threads_follow_load());
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  adapt_threads();
  EXPECT_EQ(at::get_num_threads(), 3);
}

// The threads of this process (/proc/self/task).
int threads_of_this_process() {
  return static_cast<int>(std::distance(fs::directory_iterator("/proc/self/task"), fs::directory_iterator()));
}
// The same once it is `expected`, or after 2 s: an ended team's threads exit a little after it.
int threads_of_this_process_once(int expected) {
  int count = threads_of_this_process();
  for (int look = 0; look < 40 && count != expected; ++look) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    count = threads_of_this_process();
  }
  return count;
}

// The cores a thread of this process (`tid`, 0: the caller) may run on.
std::vector<int> cores_of(pid_t tid) {
  cpu_set_t mask;
  CPU_ZERO(&mask);
  EXPECT_EQ(sched_getaffinity(tid, sizeof(mask), &mask), 0);
  std::vector<int> cores;
  for (int core = 0; core < CPU_SETSIZE; ++core)
    if (CPU_ISSET(core, &mask)) cores.push_back(core);
  return cores;
}
// The distinct sets of cores the threads of this process may run on.
std::set<std::vector<int>> cores_of_every_thread() {
  std::set<std::vector<int>> masks;
  for (const auto& task : fs::directory_iterator("/proc/self/task")) masks.insert(cores_of(std::stoi(task.path().filename())));
  return masks;
}

// A fixed count beside a load keeps its threads, and libgomp waits by its short spin count meanwhile (libgomp
// does so while its threads outnumber the cores, which a parked team of kCores + 1 makes them do): a parked
// thread and kCores others are there while the load is, gone after it. Every thread of the process keeps to the
// kCores - 1 cores the load leaves meanwhile; a process started then runs on every core. A wait the user set is
// left alone, and so is a placement the user set.
TEST(Threads, AFixedCountBesideALoadWaitsBrieflyOnTheFreeCoresUntilTheyAreAllFree) {
  if (kCores < 2) GTEST_SKIP() << "one core: a fixed count of 1 has no peer to wait for";
  EXPECT_EQ(configure_threads(kCores), kCores);
  at::parallel_for(0, 64, 1, [](int64_t, int64_t) {});  // OpenMP's own team of kCores formed first
  EXPECT_FALSE(openmp_waits_briefly());
  const int alone = threads_of_this_process();
  const std::vector<int> every_core = cores_of(0);
  ASSERT_EQ(every_core.size(), static_cast<std::size_t>(kCores)) << "run it on every core";
  {
    const BusyProcess busy;
    std::this_thread::sleep_for(std::chrono::milliseconds(1100));
    adapt_threads();
    EXPECT_TRUE(openmp_waits_briefly());
    EXPECT_EQ(at::get_num_threads(), kCores);
    EXPECT_EQ(threads_of_this_process_once(alone + kCores + 1), alone + kCores + 1);
    EXPECT_NE(openmp_wait_summary().find(std::to_string(ile::runtime::kShortSpinCount) +
                                         " spins while other processes take the cores"),
              std::string::npos)
        << openmp_wait_summary();
    const std::set<std::vector<int>> confined = cores_of_every_thread();
    ASSERT_EQ(confined.size(), 1u);
    EXPECT_EQ(confined.begin()->size(), static_cast<std::size_t>(kCores - 1));
    // A child's load is its own: it starts on every core.
    int pipe_ends[2];
    ASSERT_EQ(pipe(pipe_ends), 0);
    const pid_t child = fork();
    if (child == 0) {
      const char cores = static_cast<char>(cores_of(0).size());
      _exit(write(pipe_ends[1], &cores, 1) == 1 ? 0 : 1);
    }
    char child_cores = 0;
    EXPECT_EQ(read(pipe_ends[0], &child_cores, 1), 1);
    waitpid(child, nullptr, 0);
    close(pipe_ends[0]);
    close(pipe_ends[1]);
    EXPECT_EQ(child_cores, static_cast<char>(kCores));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  adapt_threads();
  EXPECT_FALSE(openmp_waits_briefly());
  EXPECT_EQ(threads_of_this_process_once(alone), alone);
  EXPECT_EQ(at::get_num_threads(), kCores);
  EXPECT_EQ(cores_of_every_thread(), std::set<std::vector<int>>{every_core});

  // The user's placement: the wait still shortens, the threads stay where they were.
  setenv("OMP_PROC_BIND", "true", 1);
  {
    const BusyProcess busy;
    std::this_thread::sleep_for(std::chrono::milliseconds(1100));
    adapt_threads();
    EXPECT_TRUE(openmp_waits_briefly());
    EXPECT_EQ(cores_of_every_thread(), std::set<std::vector<int>>{every_core});
  }
  unsetenv("OMP_PROC_BIND");
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  adapt_threads();

  // The user's wait setting (libgomp read it as it loaded; ILE reads it from the environment too).
  setenv("OMP_WAIT_POLICY", "ACTIVE", 1);
  {
    const BusyProcess busy;
    std::this_thread::sleep_for(std::chrono::milliseconds(1100));
    adapt_threads();
    EXPECT_FALSE(openmp_waits_briefly());
    EXPECT_EQ(openmp_wait_summary(), "OMP_WAIT_POLICY=ACTIVE");
    EXPECT_EQ(cores_of_every_thread(), std::set<std::vector<int>>{every_core});
  }
  unsetenv("OMP_WAIT_POLICY");
}

// Where a confined process keeps its threads: the cores others used least; a core it holds unless another is
// clearly freer (two processes that took one core part); among equals the caller's core, then the lowest.
TEST(Cores, TheLeastUsedCoresAreKeptAndAHeldCoreStaysUnlessAnotherIsClearlyFreer) {
  const std::vector<int> four = {0, 1, 2, 3};
  EXPECT_EQ(cores_to_keep({0.9, 0.1, 1.0, 0.0}, four, {}, 0, 2), (std::vector<int>{1, 3}));
  EXPECT_EQ(cores_to_keep({0.5, 0.5}, {0, 1}, {}, 1, 1), std::vector<int>{1});      // equals: the caller's
  EXPECT_EQ(cores_to_keep({0.52, 0.48}, {0, 1}, {}, 0, 1), std::vector<int>{0});    // equal to 0.1 of a core
  EXPECT_EQ(cores_to_keep({0.5, 0.5, 0.5}, {0, 1, 2}, {}, 7, 2), (std::vector<int>{0, 1}));  // then the lowest
  EXPECT_EQ(cores_to_keep({0.2, 0.0}, {0, 1}, {0}, 0, 1), std::vector<int>{0});     // held: 0.2 less is not enough
  EXPECT_EQ(cores_to_keep({0.5, 0.0}, {0, 1}, {0}, 0, 1), std::vector<int>{1});     // two on one core part
  EXPECT_EQ(cores_to_keep({0.0, 0.0, 1.0}, {1, 2}, {}, 2, 1), std::vector<int>{1});  // only allowed cores
  EXPECT_EQ(cores_to_keep({}, {4, 5}, {}, 0, 1), std::vector<int>{4});               // unknown: unused
  EXPECT_EQ(cores_to_keep({0.0}, {0}, {}, 0, 3), std::vector<int>{0});               // no more than allowed
}

TEST(Threads, AutoTakesTheCoresOthersLeaveAndFollowsThemAsTheyChange) {
  EXPECT_EQ(configure_threads(kAutoThreads), kCores);  // alone
  EXPECT_TRUE(threads_follow_load());
  {
    const BusyProcess busy;
    std::this_thread::sleep_for(std::chrono::milliseconds(1100));
    adapt_threads();
    EXPECT_EQ(at::get_num_threads(), std::max(1, kCores - 1));
    EXPECT_EQ(configure_threads(kAutoThreads), std::max(1, kCores - 1));  // started beside the load
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  adapt_threads();
  EXPECT_EQ(at::get_num_threads(), kCores);  // the load is gone
  // Within a second of the last look nothing changes (it is called between every chunk and minibatch).
  {
    const BusyProcess busy;
    adapt_threads();
    EXPECT_EQ(at::get_num_threads(), kCores);
  }
}

// Work that takes `per_thread_count` ms times LibTorch's threads when it runs (a small network's fork and join
// outweighing its work), or that shares `total` ms among them (a large one).
std::function<void()> sleeping_work(double per_thread_count, double total) {
  return [=] {
    const double ms = per_thread_count * at::get_num_threads() + total / at::get_num_threads();
    std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(ms));
  };
}

TEST(Threads, FastestThreadsAreTheFewestThatRunTheWorkFastest) {
  configure_threads(kCores);
  EXPECT_EQ(fastest_threads(sleeping_work(2, 0)), 1);  // slower on more threads
  EXPECT_EQ(fastest_threads(sleeping_work(0, 8)), kCores);  // faster on each doubling
  // Two threads 5 % faster than one: not enough to count.
  EXPECT_EQ(fastest_threads([] {
              std::this_thread::sleep_for(std::chrono::microseconds(at::get_num_threads() == 1 ? 4000 : 3800));
            }),
            1);
  EXPECT_EQ(fastest_threads(sleeping_work(0, 40)), kCores);  // over 30 ms on one thread: not measured
  EXPECT_EQ(at::get_num_threads(), kCores);  // as it was
}

TEST(Threads, AnAutoLimitCapsTheLoadFollowerUntilTheNextConfiguration) {
  EXPECT_EQ(configure_threads(kAutoThreads), kCores);
  limit_auto_threads(1);
  EXPECT_EQ(at::get_num_threads(), 1);
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));
  adapt_threads();
  EXPECT_EQ(at::get_num_threads(), 1);  // alone, but limited
  if (kCores > 1) EXPECT_NE(threads_summary(1).find("at most 1"), std::string::npos) << threads_summary(1);
  EXPECT_EQ(configure_threads(kAutoThreads), kCores);  // a new configuration has no limit
  EXPECT_EQ(threads_summary(kCores).find("at most"), std::string::npos);
  configure_threads(2);
  limit_auto_threads(1);  // a fixed count is not auto's to limit
  EXPECT_EQ(at::get_num_threads(), 2);
  EXPECT_THROW(limit_auto_threads(0), std::invalid_argument);
}

// Beyond kMostThreads, OpenMP crashed (100000) or took minutes to start (2000): refused, as a count below auto.
TEST(Threads, CountsBelowAutoOrAboveTheMostAreRefused) {
  EXPECT_THROW(configure_threads(kAutoThreads - 1), std::invalid_argument);
  EXPECT_THROW(configure_threads(kMostThreads + 1), std::invalid_argument);
  EXPECT_THROW(ile::runtime::set_threads_of_this_thread(kMostThreads + 1), std::invalid_argument);
  EXPECT_THROW(ile::runtime::set_threads_of_this_thread(0), std::invalid_argument);
  const char* given = std::getenv("OMP_NUM_THREADS");
  const std::string before = given != nullptr ? given : "";
  setenv("OMP_NUM_THREADS", "100000", 1);
  EXPECT_THROW(configure_threads(0), std::invalid_argument);
  if (given != nullptr) setenv("OMP_NUM_THREADS", before.c_str(), 1);
  else unsetenv("OMP_NUM_THREADS");
  EXPECT_EQ(configure_threads(1), 1);
}

}  // namespace
