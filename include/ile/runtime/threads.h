#pragma once
#include <chrono>
#include <functional>
#include <string>

// The process settings every computation of ILE runs under, whoever starts it (the `ile` command, a library
// caller, a benchmark): the allocator, denormals and the thread policy of LibTorch, OpenMP and BLAS. All are
// process-wide, as the runtimes they set are.
namespace ile::runtime {

// Keeps freed blocks in the heap: glibc otherwise returns large blocks to the OS on every free and each
// training step page-faults its tensors in again, which is very slow on these VMs. ILE_MALLOC=default in the
// environment leaves glibc's defaults, to measure the difference.
void configure_allocator();
std::string allocator_summary();
// The same settings as environment assignments for a child process ("MALLOC_...=N ..."), or "" when off.
std::string malloc_environment();

// Flushes denormal floats to zero (CPU FTZ/DAZ, as torch.set_flush_denormal(True)): a randomly initialised
// CNN on real images produces denormal activations that make inference about 7x slower here. Values below
// 1.2e-38 become 0, so embeddings can differ in the last bits. ILE_DENORMALS=keep in the environment keeps
// them, to measure the difference. Before any compute thread starts, so that threads inherit the mode.
void configure_numerics();
bool flush_denormals();

// OpenMP's wait. libgomp's threads spin up to GOMP_SPINCOUNT times (300000 by default, a few ms) before they
// sleep, so beside another busy process a waiting thread burns the time slice its parked peer needs: a 2-thread
// ile beside two busy threads described at 0.04x its solo speed. kSpinCount bounds the spinning (`ile bench
// contention` measures each value alone and under load). libgomp reads the variable in its constructor, before
// main, and the C library's environment is not set up before that either: call `bound_openmp_spinning` with the
// process's argv and envp from the executable's .preinit_array, which runs before every library's constructor
// (src/main.cpp does). Unless GOMP_SPINCOUNT or OMP_WAIT_POLICY is in envp already (the user's choice), it starts
// the executable again with GOMP_SPINCOUNT set (an exec before any constructor ran, but after the loader mapped
// LibTorch: about 0.2 s per start, measured on `ile --version`); if exec fails
// the process goes on under libgomp's default. `restore_openmp_environment`, called in main, takes ILE's setting
// out of the environment again, so that the programs ILE starts (PyTorch's side of a benchmark) keep their own.
inline constexpr long kSpinCount = 2000;
void bound_openmp_spinning(char** argv, char** envp);
void restore_openmp_environment();
// Spinning still costs beside other processes (phase 2 beside one busy thread at 0.32x its solo speed here), and
// spinning less costs alone (100 spins: 18-28 % slower). So the spin follows the load: while other processes
// take cores that this process's threads need (adapt_threads sees it), libgomp waits by the short count its
// manual gives for "more OpenMP threads than available CPUs" (kShortSpinCount, unless the user set the wait): a
// thread of ILE's parks in an OpenMP team of its own, which sleeps, for libgomp to count. Waiting alone changes,
// no thread count: results stay those of the fixed count.
inline constexpr long kShortSpinCount = 100;
inline constexpr long kLibgompSpinCount = 300000;  // libgomp's default with OMP_WAIT_POLICY unset
// Whether libgomp waits by kShortSpinCount now.
bool openmp_waits_briefly();
// The OpenMP wait settings this process runs under: the user's ("OMP_WAIT_POLICY=PASSIVE"), else ILE's or
// libgomp's spin count and the short one under load ("GOMP_SPINCOUNT=2000, 100 spins while other processes take
// the cores").
std::string openmp_wait_summary();

// The thread count that means `auto`.
inline constexpr int kAutoThreads = -1;
// The most compute threads any count may give: each is a thread of OpenMP's, and far more than the cores only
// oversubscribe them (a count of 100000 made OpenMP crash; 2000 took minutes to start).
inline constexpr int kMostThreads = 1024;
inline constexpr const char* kThreadsHelp =
    "compute threads for LibTorch, OpenMP and BLAS (0 = $OMP_NUM_THREADS if set, else all cores; auto = the cores "
    "other processes leave idle, followed during the run)";

// LibTorch starts with one thread here and OpenCV runs its own pool: give LibTorch (and OpenMP, which
// OpenBLAS uses) `threads` and keep OpenCV to one so that the two pools do not fight. 0 = $OMP_NUM_THREADS
// where set (ile launch sets each rank's share), else all cores; kAutoThreads = the cores other processes
// leave idle, followed as they change (see adapt_threads). Returns the threads set now; throws
// std::invalid_argument below kAutoThreads or above kMostThreads (also for such an $OMP_NUM_THREADS).
int configure_threads(int threads);
// OpenMP's thread count is each thread's own: a thread that computes, other than the one that called
// configure_threads, calls this first, so that its parallel regions (ATen's, the cluster memory's) use the
// process's count instead of OpenMP's default.
void adopt_process_threads();
// Sets the compute threads of the calling thread alone (OpenMP's count is each thread's, and ATen's parallel
// regions follow it), for work with a budget of its own beside the process's, such as Recognizer::retrain.
// Returns the count the thread had, to set back; throws std::invalid_argument outside 1 to kMostThreads.
int set_threads_of_this_thread(int threads);
// Whether configure_threads was given kAutoThreads.
bool threads_follow_load();
// The fewest threads, of 1 and the powers of two up to the machine's cores, that run `work` fastest (all the
// cores when the most measured are): a count counts as faster only when the median of its timed runs is 10 %
// below the best so far (5 timed runs each, taken in turns, after an untimed one each, which also warms oneDNN's
// kernels for that count). A small network runs slower on more threads (a 32 px MobileNetV2 classify: 1.7 ms on
// one thread, 2.6 ms on two here), since each layer's fork and join then outweighs its work. Work whose first
// timed run on one thread takes over 30 ms is taken to use every core without measuring (its threads' overhead
// is small beside it, and measuring would take seconds). Leaves LibTorch's threads as it found them.
int fastest_threads(const std::function<void()>& work);
// With threads = auto, the most threads the load follower gives from now on (what fastest_threads found for the
// work at hand; Recognizer::open measures its classify); lowers LibTorch's threads to it at once. Until the
// next configure_threads.
void limit_auto_threads(int most);
// "N thread(s)", with " (auto: following the load)" when they do, and ", at most M" under limit_auto_threads:
// what a command logs of its threads.
std::string threads_summary(int threads);
// At most once a second, from the cores that other processes used since the last call: with threads = auto, sets
// LibTorch's threads to the cores they left idle (at least 1, at most limit_auto_threads's), for the calling
// thread too (OpenMP's count is each thread's): OpenMP threads that outnumber the free cores spin waiting for
// peers the scheduler parked (about 30x slower here); one fewer thread only loses that core. With a fixed count
// that outnumbers them, until the cores are free again, OpenMP's threads wait by kShortSpinCount and every
// thread of the process keeps to as many cores as the others leave (cores.h's cores_to_keep; not when the user
// placed OpenMP's threads, by OMP_PROC_BIND, OMP_PLACES or GOMP_CPU_AFFINITY): there its threads take turns, and
// the scheduler moves the other processes' threads to the rest, instead of each barrier waiting for a peer parked
// behind another process (README, "A shared CPU", has the figures). The count, and so the numbers, stay. Call it
// only between parallel regions (between minibatches and chunks).
void adapt_threads();
// Cores' worth of CPU time that processes other than this one used over the last `window`, from /proc/stat
// less this process's own time (/proc/self/stat).
double cores_used_by_others(std::chrono::milliseconds window);

// The BLAS shared library actually mapped into this process, read from /proc/self/maps.
std::string loaded_blas_library();

}  // namespace ile::runtime
