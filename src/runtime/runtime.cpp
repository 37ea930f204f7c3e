#include "ile/runtime/threads.h"
#include "ile/runtime/cores.h"
#include "ile/runtime/process.h"

#include <spdlog/spdlog.h>

#include <ATen/Context.h>
#include <ATen/Parallel.h>
#include <malloc.h>
#include <omp.h>
#include <opencv2/core/utility.hpp>
#include <opencv2/core/utils/logger.hpp>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <limits>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <dirent.h>
#include <pthread.h>
#include <sched.h>
#include <unistd.h>

namespace ile::runtime {

namespace {

// glibc refuses mmap thresholds above half its 64 MiB heap size.
constexpr int kMmapThreshold = 32 << 20;
constexpr int kTrimThreshold = 1 << 30;

bool allocator_tuned() {
  const char* setting = std::getenv("ILE_MALLOC");
  return setting == nullptr || std::string(setting) != "default";
}

}  // namespace

void configure_allocator() {
  if (!allocator_tuned()) return;
  mallopt(M_MMAP_THRESHOLD, kMmapThreshold);
  mallopt(M_TRIM_THRESHOLD, kTrimThreshold);
  // Blocks above the threshold's 32 MiB cap (a batch of 64 at 128 px has such activations) would still be
  // mmapped, and faulted in, on every use: no mmap at all keeps them in the heap too.
  mallopt(M_MMAP_MAX, 0);
}

std::string allocator_summary() {
  if (!allocator_tuned()) return "glibc malloc defaults (ILE_MALLOC=default)";
  return "glibc malloc, mmap threshold " + std::to_string(kMmapThreshold >> 20) + " MiB, trim threshold " +
         std::to_string(kTrimThreshold >> 20) + " MiB, no mmap";
}

std::string malloc_environment() {
  if (!allocator_tuned()) return "";
  return "MALLOC_MMAP_THRESHOLD_=" + std::to_string(kMmapThreshold) +
         " MALLOC_TRIM_THRESHOLD_=" + std::to_string(kTrimThreshold) + " MALLOC_MMAP_MAX_=0";
}

void configure_numerics() {
  if (flush_denormals()) at::globalContext().setFlushDenormal(true);
}

bool flush_denormals() {
  const char* setting = std::getenv("ILE_DENORMALS");
  return setting == nullptr || std::string(setting) != "keep";
}

namespace {

// Marks the environment that bound_openmp_spinning gave the executable it started again.
constexpr char kBoundedMarker[] = "ILE_BOUNDED_OPENMP_SPINNING=1";
bool spinning_bounded_by_ile = false;  // constant-initialised: set before any constructor runs

bool starts_with(const char* text, const char* prefix) {
  while (*prefix != '\0')
    if (*text++ != *prefix++) return false;
  return true;
}

}  // namespace

void bound_openmp_spinning(char** argv, char** envp) {
  std::size_t count = 0;
  bool set_already = false;
  for (; envp[count] != nullptr; ++count) {
    spinning_bounded_by_ile = spinning_bounded_by_ile || starts_with(envp[count], kBoundedMarker);
    set_already = set_already || starts_with(envp[count], "GOMP_SPINCOUNT=") ||
                  starts_with(envp[count], "OMP_WAIT_POLICY=");
  }
  if (set_already) return;
  // "GOMP_SPINCOUNT=" and kSpinCount's digits, without the C library (it is not set up yet).
  static char setting[40] = "GOMP_SPINCOUNT=";
  char digits[20];
  int length = 0;
  for (long value = kSpinCount; length == 0 || value > 0; value /= 10) digits[length++] = char('0' + value % 10);
  char* end = setting + sizeof("GOMP_SPINCOUNT=") - 1;
  while (length > 0) *end++ = digits[--length];
  *end = '\0';
  std::vector<char*> environment(envp, envp + count);  // operator new works before constructors
  environment.push_back(setting);
  environment.push_back(const_cast<char*>(kBoundedMarker));
  environment.push_back(nullptr);
  ::execve("/proc/self/exe", argv, environment.data());
}

void restore_openmp_environment() {
  if (!spinning_bounded_by_ile) return;
  ::unsetenv("GOMP_SPINCOUNT");
  ::unsetenv("ILE_BOUNDED_OPENMP_SPINNING");
}

namespace {

// The OpenMP wait settings the user gave in the environment ("" when none): ILE's own is out of it by now.
std::string users_openmp_wait() {
  std::string settings;
  for (const char* name : {"GOMP_SPINCOUNT", "OMP_WAIT_POLICY"})
    if (const char* value = std::getenv(name); value != nullptr)
      settings += (settings.empty() ? "" : " ") + std::string(name) + "=" + value;
  return settings;
}

}  // namespace

std::string openmp_wait_summary() {
  const std::string users = users_openmp_wait();
  if (!users.empty()) return users;
  return (spinning_bounded_by_ile ? "GOMP_SPINCOUNT=" + std::to_string(kSpinCount) : std::string("libgomp's defaults")) +
         ", " + std::to_string(kShortSpinCount) + " spins while other processes take the cores";
}

namespace {

struct CpuTimes {
  double all_busy = 0;             // ticks every core spent outside idle and iowait
  std::vector<double> core_busy;   // the same of each core, by its number
  double own = 0;                  // ticks of this process (user + system, all threads)
  std::chrono::steady_clock::time_point at;
};

// utime + stime of a /proc/PID/stat file, in clock ticks: the command name in parentheses may hold spaces; they
// are fields 14 and 15.
double process_ticks(const std::string& stat_file) {
  std::ifstream stat(stat_file);
  const std::string line((std::istreambuf_iterator<char>(stat)), std::istreambuf_iterator<char>());
  if (line.rfind(')') == std::string::npos) return 0;  // the process is gone
  std::istringstream fields(line.substr(line.rfind(')') + 2));
  std::string field;
  for (int i = 3; i <= 13; ++i) fields >> field;
  double utime = 0, stime = 0;
  fields >> utime >> stime;
  return utime + stime;
}

CpuTimes read_cpu_times() {
  CpuTimes times;
  times.at = std::chrono::steady_clock::now();
  std::ifstream stat("/proc/stat");
  // "cpu" (all cores), then "cpu0", "cpu1", ...; the other lines follow.
  for (std::string line; std::getline(stat, line) && line.rfind("cpu", 0) == 0;) {
    std::istringstream fields(line);
    std::string cpu;
    double user = 0, nice = 0, system = 0, idle = 0, iowait = 0, irq = 0, softirq = 0, steal = 0;
    fields >> cpu >> user >> nice >> system >> idle >> iowait >> irq >> softirq >> steal;
    const double busy = user + nice + system + irq + softirq + steal;
    if (cpu == "cpu") {
      times.all_busy = busy;
    } else {
      const auto core = static_cast<std::size_t>(std::atoi(cpu.c_str() + 3));
      if (times.core_busy.size() <= core) times.core_busy.resize(core + 1, 0.0);
      times.core_busy[core] = busy;
    }
  }
  times.own = process_ticks("/proc/self/stat");
  return times;
}

// `ticks` of CPU time between the two looks as cores' worth (0 for a negative count, or looks not apart).
double cores_of_ticks(double ticks, const CpuTimes& before, const CpuTimes& after) {
  const double seconds = std::chrono::duration<double>(after.at - before.at).count();
  if (seconds <= 0) return 0;
  return std::max(0.0, ticks) / static_cast<double>(sysconf(_SC_CLK_TCK)) / seconds;
}

double cores_used_between(const CpuTimes& before, const CpuTimes& after) {
  return cores_of_ticks((after.all_busy - before.all_busy) - (after.own - before.own), before, after);
}

// Cores' worth of each core that other processes used between the two looks: this process's own time is taken
// as spread evenly over `own_cores` (where its threads may run), as /proc tells no thread's time by core.
std::vector<double> cores_used_by_others_between(const CpuTimes& before, const CpuTimes& after,
                                                 const std::vector<int>& own_cores) {
  std::vector<double> others(after.core_busy.size(), 0.0);
  if (before.core_busy.size() != after.core_busy.size()) return others;
  const double own_share = own_cores.empty() ? 0 : (after.own - before.own) / static_cast<double>(own_cores.size());
  for (std::size_t core = 0; core < others.size(); ++core) {
    const bool own = std::find(own_cores.begin(), own_cores.end(), static_cast<int>(core)) != own_cores.end();
    others[core] = cores_of_ticks(after.core_busy[core] - before.core_busy[core] - (own ? own_share : 0), before, after);
  }
  return others;
}

int machine_cores() { return static_cast<int>(std::max(1u, std::thread::hardware_concurrency())); }

// Threads for the cores `others` leaves: a core counts as taken once another process used 0.6 of it.
int threads_beside(double others) {
  return std::max(1, machine_cores() - static_cast<int>(std::floor(others + 0.4)));
}

// A thread parked in an OpenMP team of its own, whose threads sleep in its pool until it ends: libgomp counts
// them, so that its threads outnumber the cores and it waits by its short spin count (see
// openmp_waits_briefly). Never destroyed: at exit the parked thread stays blocked, as the process ends.
class ParkedOpenMPTeam {
 public:
  bool parked() const { return thread_.joinable(); }
  void set(bool park) {
    if (park == parked()) return;
    if (park) {
      release_ = false;
      thread_ = std::thread([this] {
#pragma omp parallel num_threads(machine_cores() + 1)
        {
          volatile int formed = omp_get_num_threads();  // an empty region formed no team libgomp counted here
          (void)formed;
        }
        std::unique_lock<std::mutex> lock(mutex_);
        released_.wait(lock, [this] { return release_; });
      });
    } else {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        release_ = true;
      }
      released_.notify_one();
      thread_.join();  // its end frees its pool, which libgomp uncounts
    }
  }

 private:
  std::thread thread_;
  std::mutex mutex_;
  std::condition_variable released_;
  bool release_ = false;
};

// Every thread of this process kept to some of the cores it may use (cores_to_keep), or let run on all of them
// again. Threads started meanwhile inherit their starter's cores, so `keep` applies to all threads each time; a
// child process (fork) gets every allowed core back, its load not being this process's.
class CoreConfinement {
 public:
  // Every thread back on the cores the process may use, which are captured again (configure_threads).
  void reset() {
    keep({});
    static const bool reset_in_children = pthread_atfork(nullptr, nullptr, [] {
      if (confined_.load()) sched_setaffinity(0, sizeof(allowed_mask_), &allowed_mask_);
    }) == 0;
    (void)reset_in_children;
    CPU_ZERO(&allowed_mask_);
    allowed_.clear();
    if (sched_getaffinity(0, sizeof(allowed_mask_), &allowed_mask_) != 0) return;
    for (int core = 0; core < CPU_SETSIZE; ++core)
      if (CPU_ISSET(core, &allowed_mask_)) allowed_.push_back(core);
  }
  const std::vector<int>& allowed() const { return allowed_; }
  const std::vector<int>& kept() const { return kept_; }  // empty: not confined
  // `cores` empty: back to every allowed core.
  void keep(const std::vector<int>& cores) {
    if (cores.empty() && kept_.empty()) return;
    cpu_set_t mask;
    CPU_ZERO(&mask);
    for (const int core : cores.empty() ? allowed_ : cores) CPU_SET(core, &mask);
    confined_ = !cores.empty();
    if (DIR* tasks = opendir("/proc/self/task")) {
      while (const dirent* task = readdir(tasks))
        if (task->d_name[0] != '.') sched_setaffinity(std::atoi(task->d_name), sizeof(mask), &mask);  // gone: ESRCH
      closedir(tasks);
    }
    kept_ = cores;
  }

 private:
  std::vector<int> allowed_, kept_;
  static inline cpu_set_t allowed_mask_;  // for the fork handler, which may not allocate
  static inline std::atomic<bool> confined_{false};
};

// Whether the user placed OpenMP's threads: ILE then leaves every thread where it may run.
bool users_openmp_placement() {
  for (const char* name : {"OMP_PROC_BIND", "OMP_PLACES", "GOMP_CPU_AFFINITY"})
    if (std::getenv(name) != nullptr) return true;
  return false;
}

struct LoadFollower {
  std::mutex mutex;  // threads of several Recognizers adapt; one looks at a time
  bool on = false;
  int most = std::numeric_limits<int>::max();  // limit_auto_threads's
  CpuTimes last;
  ParkedOpenMPTeam& parked_team = *new ParkedOpenMPTeam;
  CoreConfinement cores;
};

LoadFollower& load_follower() {
  static LoadFollower follower;
  return follower;
}

// Runnable threads of other processes now: /proc/stat's procs_running less this thread, the least of three
// looks 20 ms apart so that a passing process does not count.
int threads_running_elsewhere() {
  int fewest = std::numeric_limits<int>::max();
  for (int look = 0; look < 3; ++look) {
    if (look > 0) std::this_thread::sleep_for(std::chrono::milliseconds(20));
    std::ifstream stat("/proc/stat");
    std::string name;
    int running = 1;
    for (std::string line; std::getline(stat, line);)
      if (std::istringstream(line) >> name >> running && name == "procs_running") break;
    fewest = std::min(fewest, running - 1);
  }
  return std::max(0, fewest);
}

}  // namespace

double cores_used_by_others(std::chrono::milliseconds window) {
  const CpuTimes before = read_cpu_times();
  std::this_thread::sleep_for(window);
  return cores_used_between(before, read_cpu_times());
}

int configure_threads(int threads) {
  if (threads < kAutoThreads || threads > kMostThreads)
    throw std::invalid_argument("threads must be auto, 0 (all cores) or a count up to " + std::to_string(kMostThreads) +
                                ", not " + std::to_string(threads));
  // `ile launch` (as torchrun) gives each rank its share of the cores in OMP_NUM_THREADS.
  const char* launched = std::getenv("OMP_NUM_THREADS");
  const int given = launched != nullptr ? std::atoi(launched) : 0;
  if (threads == 0 && given > kMostThreads)
    throw std::invalid_argument("OMP_NUM_THREADS=" + std::string(launched) + ": more than " +
                                std::to_string(kMostThreads) + " threads");
  cv::setNumThreads(1);
  LoadFollower& follower = load_follower();
  const std::lock_guard<std::mutex> lock(follower.mutex);
  follower.on = threads == kAutoThreads;
  follower.most = std::numeric_limits<int>::max();
  follower.last = read_cpu_times();  // what adapt_threads measures from
  follower.parked_team.set(false);   // spinning as usual, on every core, until adapt_threads sees a load
  follower.cores.reset();
  if (threads == kAutoThreads) {
    threads = threads_beside(cores_used_by_others(std::chrono::milliseconds(250)));
    follower.last = read_cpu_times();
  } else if (threads == 0) {
    threads = given > 0 ? given : machine_cores();
  }
  at::set_num_threads(threads);  // also sets OpenMP's count, which OpenBLAS follows
  const int others = threads_running_elsewhere();
  if (!follower.on && threads > 1 && threads + others > machine_cores())
    spdlog::warn("{} other thread(s) are running on this machine's {} cores: {} threads of ile wait for each other "
                 "whenever one is parked, which can make it many times slower; --run.threads auto (or --threads auto) "
                 "follows the load",
                 others, machine_cores(), threads);
  return threads;
}

bool threads_follow_load() { return load_follower().on; }

int fastest_threads(const std::function<void()>& work) {
  const int kept = at::get_num_threads();
  std::vector<int> counts = {1};
  while (counts.back() * 2 <= machine_cores()) counts.push_back(counts.back() * 2);
  const auto seconds_of = [&](int threads) {
    at::set_num_threads(threads);
    const auto start = std::chrono::steady_clock::now();
    work();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  int fastest = machine_cores();  // also when the most threads measured are the fastest
  seconds_of(1);
  if (counts.size() > 1 && seconds_of(1) <= 0.030) {
    constexpr int kRuns = 5;
    for (std::size_t c = 1; c < counts.size(); ++c) seconds_of(counts[c]);
    std::vector<std::vector<double>> runs(counts.size());
    for (int run = 0; run < kRuns; ++run)
      for (std::size_t c = 0; c < counts.size(); ++c) runs[c].push_back(seconds_of(counts[c]));
    const auto median = [](std::vector<double> v) {
      std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
      return v[v.size() / 2];
    };
    std::size_t best = 0;
    for (std::size_t c = 1; c < counts.size(); ++c)
      if (median(runs[c]) < 0.9 * median(runs[best])) best = c;
    if (best + 1 < counts.size()) fastest = counts[best];
  }
  at::set_num_threads(kept);
  return fastest;
}

void limit_auto_threads(int most) {
  if (most < 1) throw std::invalid_argument("an auto thread limit must be at least 1");
  LoadFollower& follower = load_follower();
  const std::lock_guard<std::mutex> lock(follower.mutex);
  if (!follower.on) return;
  follower.most = most;
  if (at::get_num_threads() > most) at::set_num_threads(most);
}

std::string threads_summary(int threads) {
  const LoadFollower& follower = load_follower();
  std::string summary = std::to_string(threads) + " thread(s)";
  if (follower.on && follower.most < machine_cores())
    summary += " (auto: following the load, at most " + std::to_string(follower.most) + ")";
  else if (follower.on)
    summary += " (auto: following the load)";
  return summary;
}

void adapt_threads() {
  LoadFollower& follower = load_follower();
  const std::unique_lock<std::mutex> lock(follower.mutex, std::try_to_lock);
  if (!lock.owns_lock()) return;  // another thread is looking
  // Called between every chunk and minibatch: the clock first, /proc only once a second.
  if (std::chrono::steady_clock::now() - follower.last.at < std::chrono::seconds(1)) return;
  const CpuTimes now = read_cpu_times();
  const double others = cores_used_between(follower.last, now);
  const int free_cores = threads_beside(others);
  if (follower.on)  // also when unchanged: another thread may have set it, and OpenMP's is per thread
    at::set_num_threads(std::min(follower.most, free_cores));
  const bool brief = users_openmp_wait().empty() && at::get_num_threads() > free_cores;
  if (brief != follower.parked_team.parked())
    spdlog::debug("other processes used {:.1f} cores: OpenMP's threads now wait by {} spins", others,
                  brief ? kShortSpinCount : spinning_bounded_by_ile ? kSpinCount : kLibgompSpinCount);
  follower.parked_team.set(brief);
  CoreConfinement& cores = follower.cores;
  const bool confine = brief && !users_openmp_placement() && free_cores < static_cast<int>(cores.allowed().size());
  const std::vector<int> kept =
      confine ? cores_to_keep(cores_used_by_others_between(follower.last, now,
                                                           cores.kept().empty() ? cores.allowed() : cores.kept()),
                              cores.allowed(), cores.kept(), sched_getcpu(), free_cores)
              : std::vector<int>{};
  if (kept != cores.kept()) {
    std::string where = kept.empty() ? "every core" : "core(s)";
    for (const int core : kept) where += " " + std::to_string(core);
    spdlog::debug("other processes used {:.1f} cores: this process's threads now run on {}", others, where);
  }
  cores.keep(kept);  // each time: threads started since then too
  follower.last = now;
}

bool openmp_waits_briefly() {
  LoadFollower& follower = load_follower();
  const std::lock_guard<std::mutex> lock(follower.mutex);  // adapt_threads parks and releases under it
  return follower.parked_team.parked();
}

void adopt_process_threads() { at::set_num_threads(at::get_num_threads()); }

int set_threads_of_this_thread(int threads) {
  if (threads < 1 || threads > kMostThreads)
    throw std::invalid_argument("a thread's compute threads must be from 1 to " + std::to_string(kMostThreads) +
                                ", not " + std::to_string(threads));
  const int previous = at::get_num_threads();  // first, so that ATen's lazy per-thread set-up cannot undo the next
  omp_set_num_threads(threads);
  return previous;
}

std::string loaded_blas_library() {
  std::ifstream maps("/proc/self/maps");
  std::string line;
  while (std::getline(maps, line)) {
    const auto slash = line.find('/');
    if (slash == std::string::npos) continue;
    const std::string path = line.substr(slash);
    const std::string file = path.substr(path.rfind('/') + 1);
    if (file.rfind("libblas.so", 0) == 0 || file.rfind("libopenblas", 0) == 0 || file.rfind("libmkl_rt", 0) == 0)
      return path;
  }
  return "none mapped";
}

void configure_process() {
  restore_openmp_environment();
  configure_allocator();
  configure_numerics();
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_ERROR);
}

double cpu_seconds_of(pid_t pid) {
  return process_ticks("/proc/" + std::to_string(pid) + "/stat") / static_cast<double>(sysconf(_SC_CLK_TCK));
}

}  // namespace ile::runtime
