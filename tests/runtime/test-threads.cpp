// The thread policy every caller gets: a fixed count is kept whatever the load; `auto` takes the cores other
// processes leave idle and follows them as they change. Run alone: the test makes the load it measures.
#include "ile/runtime/threads.h"

#include <ATen/Parallel.h>
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <stdexcept>
#include <thread>

namespace {

using ile::runtime::adapt_threads;
using ile::runtime::configure_threads;
using ile::runtime::kAutoThreads;
using ile::runtime::threads_follow_load;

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

TEST(Threads, BelowAutoIsRefused) {
  EXPECT_THROW(configure_threads(kAutoThreads - 1), std::invalid_argument);
}

}  // namespace
