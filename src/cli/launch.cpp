#include "launch.h"
#include "commands.h"
#include "options.h"

#include "ile/dist/agent_store.h"
#include "ile/dist/world.h"
#include "ile/experiment/runner.h"
#include "ile/runtime/threads.h"

#include <spdlog/spdlog.h>

#include <fcntl.h>
#include <poll.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

// `ile launch`: a process supervisor in the manner of torchrun. It starts --nproc ranks of a command on this
// host with torchrun's environment, prefixes their output with the rank, forwards signals, and when one rank
// fails stops the others.
namespace ile::cli {

namespace {

namespace fs = std::filesystem;

std::atomic<int> forwarded_signal{0};
void remember_signal(int signal) { forwarded_signal = signal; }

// One rank's child process and the pipes its stdout and stderr come through.
struct Rank {
  int rank = 0;
  pid_t pid = -1;
  int out = -1, err = -1;
  std::string out_tail, err_tail;  // a line not yet ended
  bool prefixed = true;            // lines start "[rank r] " (in a world of several)
  bool running = true;
  int status = 0;
};

void write_lines(const Rank& r, std::string& tail, const char* data, std::size_t size, FILE* stream, bool flush_all) {
  tail.append(data, size);
  const std::string prefix = r.prefixed ? "[rank " + std::to_string(r.rank) + "] " : "";
  std::size_t start = 0;
  for (std::size_t end; (end = tail.find('\n', start)) != std::string::npos; start = end + 1)
    std::fprintf(stream, "%s%.*s\n", prefix.c_str(), static_cast<int>(end - start), tail.data() + start);
  tail.erase(0, start);
  if (flush_all && !tail.empty()) {
    std::fprintf(stream, "%s%s\n", prefix.c_str(), tail.c_str());
    tail.clear();
  }
  std::fflush(stream);
}

// Forwards what rank `r`'s stdout or stderr pipe holds, line by line: one read, or with `to_end` every read up to
// the end of the stream. At the end the unfinished line is written too and the pipe closed.
void forward(Rank& r, bool is_err, bool to_end) {
  int& fd = is_err ? r.err : r.out;
  std::string& tail = is_err ? r.err_tail : r.out_tail;
  FILE* stream = is_err ? stderr : stdout;
  char buffer[65536];
  while (fd >= 0) {
    const ssize_t got = ::read(fd, buffer, sizeof(buffer));
    if (got > 0) {
      write_lines(r, tail, buffer, static_cast<std::size_t>(got), stream, false);
      if (!to_end) return;
    } else if (got < 0 && errno == EINTR) {
      if (!to_end) return;
    } else {
      write_lines(r, tail, buffer, 0, stream, true);
      ::close(fd);
      fd = -1;
    }
  }
}

pid_t spawn(const std::vector<std::string>& command, const std::vector<std::string>& environment, int out, int err) {
  std::vector<char*> argv, envp;
  for (const std::string& word : command) argv.push_back(const_cast<char*>(word.c_str()));
  argv.push_back(nullptr);
  for (const std::string& entry : environment) envp.push_back(const_cast<char*>(entry.c_str()));
  envp.push_back(nullptr);
  const std::string cannot_execute = "launch: cannot execute " + command.front() + ": ";  // built before the fork
  const pid_t parent = ::getpid();
  const pid_t pid = ::fork();
  if (pid == 0) {  // only async-signal-safe calls until exec (strerrordesc_np reads a constant table)
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);  // a launcher that dies leaves no orphan
    if (::getppid() != parent) ::_exit(127);
    ::setpgid(0, 0);  // its own process group, so that a signal reaches what the rank starts too
    ::dup2(out, STDOUT_FILENO);
    ::dup2(err, STDERR_FILENO);
    ::execvpe(argv[0], argv.data(), envp.data());
    const char* why = ::strerrordesc_np(errno);
    if (why == nullptr) why = "unknown error";
    (void)!::write(STDERR_FILENO, cannot_execute.data(), cannot_execute.size());
    (void)!::write(STDERR_FILENO, why, std::strlen(why));
    (void)!::write(STDERR_FILENO, "\n", 1);
    ::_exit(127);
  }
  if (pid < 0) throw std::runtime_error(std::string("launch: fork failed: ") + std::strerror(errno));
  ::setpgid(pid, pid);  // also here, so that no signal can come before the child has done it
  return pid;
}

std::string describe_status(int status) {
  if (WIFEXITED(status)) return "exit status " + std::to_string(WEXITSTATUS(status));
  if (WIFSIGNALED(status)) return std::string("signal ") + strsignal(WTERMSIG(status));
  return "status " + std::to_string(status);
}

// "killed by signal 9 (SIGKILL)" or "exited with status 3".
std::string how_it_ended(int status) {
  if (WIFSIGNALED(status)) {
    const char* name = sigabbrev_np(WTERMSIG(status));
    return "killed by signal " + std::to_string(WTERMSIG(status)) + (name ? std::string(" (SIG") + name + ")" : "");
  }
  return WIFEXITED(status) ? "exited with status " + std::to_string(WEXITSTATUS(status)) : describe_status(status);
}

int exit_code_of(int status) {
  return WIFEXITED(status) ? std::max(1, WEXITSTATUS(status)) : 128 + WTERMSIG(status);
}

std::string read_position(const fs::path& file) {
  std::ifstream in(file);
  std::string position;
  std::getline(in, position);
  return position;
}

// A launch's id (TORCHELASTIC_RUN_ID): 16 hex digits from the kernel's random source.
std::string new_run_id() {
  std::random_device random;
  return fmt::format("{:08x}{:08x}", random(), random());
}

// The launchers' keys in the agent store; a rank's own are below /worker/attempt_<N> (dist::store_client).
std::string key(const std::string& what, int attempt) { return "launch/" + what + "/" + std::to_string(attempt); }
std::string beat_key(int node) { return "launch/beat/" + std::to_string(node); }

// Each launcher beats once a second through its own client of the agent store, so that the others can tell a
// launcher that is gone (its host died) from one that waits.
class LauncherBeat {
 public:
  LauncherBeat(const dist::WorldConfig& where, int node) : store_(where, false), thread_([this, node] {
    try {
      while (!stop_) {
        store_.add(beat_key(node), 1);
        for (int i = 0; i < 10 && !stop_; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    } catch (const std::exception&) {  // host 0's launcher is gone: the main loop finds out and says so
    }
  }) {}
  ~LauncherBeat() {
    stop_ = true;
    thread_.join();
  }

 private:
  dist::AgentStore store_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

// How one attempt of this host's ranks ended.
struct Attempt {
  bool succeeded = false;
  bool interrupted = false;  // the launcher was told to stop (SIGINT, SIGTERM)
  bool reported = false;     // this launcher reported the attempt's failure: it decides about the restart
  int exit_code = 0;
  std::string cause;      // "rank 1 killed by signal 9 (SIGKILL) in phase 2 of step 3/5"
  std::string signature;  // the cause without the rank: the same twice in a row stops the restarts
};

class Launcher {
 public:
  Launcher(const LaunchOptions& o, std::vector<std::string> program)
      : o_(o), program_(std::move(program)), world_size_(o.nproc * o.nnodes) {
    const int port = o.master_port != 0 ? o.master_port : dist::free_port();
    const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
    threads_ = o.threads_per_rank > 0 ? o.threads_per_rank : std::max(1, cores / o.nproc);
    where_ = dist::WorldConfig{world_size_, 0, o.master_addr, port, o.timeout_seconds};
    store_ = std::make_unique<dist::AgentStore>(where_, o.node_rank == 0);
    beat_ = std::make_unique<LauncherBeat>(where_, o.node_rank);
    if (o.node_rank == 0) {
      run_id_ = new_run_id();
      store_->set("launch/run_id", run_id_);
    } else {
      run_id_ = store_->wait_get("launch/run_id", std::chrono::seconds(o.timeout_seconds));
    }
    char folder[] = "/tmp/ile-launch-XXXXXX";
    if (::mkdtemp(folder) == nullptr)
      throw std::runtime_error(std::string("launch: cannot make a temporary folder: ") + std::strerror(errno));
    positions_ = folder;
    spdlog::info("launch: ranks {}..{} of {} on this host, {} thread(s) each, rendezvous at {}:{}{}",
                 o.node_rank * o.nproc, o.node_rank * o.nproc + o.nproc - 1, world_size_, threads_, o.master_addr,
                 port, o.max_restarts > 0 ? fmt::format(", up to {} restart(s)", o.max_restarts) : "");
    for (char** entry = environ; *entry != nullptr; ++entry)
      if (!overridden(*entry)) inherited_.emplace_back(*entry);
  }
  ~Launcher() {
    std::error_code ignored;
    fs::remove_all(positions_, ignored);
  }

  int run() {
    for (int attempt = 0;; ++attempt) {
      Attempt a = run_attempt(attempt);
      if (a.succeeded) return finish(attempt);
      if (a.interrupted) return a.exit_code;
      std::string verdict;
      if (a.reported) {
        verdict = decide(attempt, a);
        store_->set(key("signature", attempt), a.signature);
        store_->set(key("verdict", attempt), verdict);
      } else {
        verdict = store_->wait_get(key("verdict", attempt), std::chrono::seconds(o_.timeout_seconds));
        a.cause = store_->get(key("failed", attempt)).value_or(a.cause);
      }
      if (verdict != "restart") {
        spdlog::error("launch: {}{}", a.cause, verdict.empty() ? "" : "; " + verdict);
        return a.exit_code != 0 ? a.exit_code : 1;
      }
      spdlog::warn("launch: restart {}/{}: {}", attempt + 1, o_.max_restarts, a.cause);
    }
  }

 private:
  static bool overridden(const std::string& entry) {
    for (const char* name : {"WORLD_SIZE=", "RANK=", "LOCAL_RANK=", "LOCAL_WORLD_SIZE=", "GROUP_RANK=", "MASTER_ADDR=",
                             "MASTER_PORT=", "OMP_NUM_THREADS=", "TORCHELASTIC_RESTART_COUNT=",
                             "TORCHELASTIC_MAX_RESTARTS=", "TORCHELASTIC_RUN_ID=", "TORCHELASTIC_USE_AGENT_STORE="})
      if (entry.rfind(name, 0) == 0) return true;
    return entry.rfind(std::string(experiment::kPositionFileVariable) + "=", 0) == 0;
  }

  fs::path position_file(int rank) const { return positions_ / ("rank-" + std::to_string(rank)); }

  std::vector<Rank> start_ranks(int attempt) {
    std::vector<Rank> ranks(static_cast<std::size_t>(o_.nproc));
    for (int local = 0; local < o_.nproc; ++local) {
      Rank& r = ranks[static_cast<std::size_t>(local)];
      r.rank = o_.node_rank * o_.nproc + local;
      r.prefixed = world_size_ > 1;
      std::ofstream(position_file(r.rank), std::ios::trunc).flush();
      int out[2], err[2];
      if (::pipe2(out, O_CLOEXEC) != 0 || ::pipe2(err, O_CLOEXEC) != 0)
        throw std::runtime_error(std::string("launch: pipe failed: ") + std::strerror(errno));
      std::vector<std::string> environment = inherited_;
      environment.push_back("WORLD_SIZE=" + std::to_string(world_size_));
      environment.push_back("RANK=" + std::to_string(r.rank));
      environment.push_back("LOCAL_RANK=" + std::to_string(local));
      environment.push_back("LOCAL_WORLD_SIZE=" + std::to_string(o_.nproc));
      environment.push_back("GROUP_RANK=" + std::to_string(o_.node_rank));
      environment.push_back("MASTER_ADDR=" + o_.master_addr);
      environment.push_back("MASTER_PORT=" + std::to_string(where_.master_port));
      environment.push_back("OMP_NUM_THREADS=" + std::to_string(threads_));
      environment.push_back("TORCHELASTIC_RESTART_COUNT=" + std::to_string(attempt));
      environment.push_back("TORCHELASTIC_MAX_RESTARTS=" + std::to_string(o_.max_restarts));
      environment.push_back("TORCHELASTIC_RUN_ID=" + run_id_);
      environment.push_back("TORCHELASTIC_USE_AGENT_STORE=True");
      environment.push_back(std::string(experiment::kPositionFileVariable) + "=" + position_file(r.rank).string());
      r.pid = spawn(program_, environment, out[1], err[1]);
      ::close(out[1]);
      ::close(err[1]);
      r.out = out[0];
      r.err = err[0];
    }
    return ranks;
  }

  Attempt run_attempt(int attempt) {
    std::vector<Rank> ranks = start_ranks(attempt);
    Attempt a;
    int failed_rank = -1, failed_status = 0;
    bool peers_failed = false;
    std::optional<std::chrono::steady_clock::time_point> stopping;  // when the survivors were told to stop
    auto last_look = std::chrono::steady_clock::now();
    const auto stop_all = [&](int signal) {
      for (const Rank& r : ranks)
        if (r.running) ::kill(-r.pid, signal);
      if (!stopping) stopping = std::chrono::steady_clock::now();
    };
    for (;;) {
      if (const int signal = forwarded_signal.exchange(0); signal != 0) {
        spdlog::warn("launch: forwarding {} to every rank", strsignal(signal));
        a.interrupted = true;
        stop_all(signal);
      }
      std::vector<pollfd> fds;
      std::vector<std::pair<Rank*, bool>> owners;  // rank, is stderr
      for (Rank& r : ranks) {
        if (r.out >= 0) fds.push_back({r.out, POLLIN, 0}), owners.emplace_back(&r, false);
        if (r.err >= 0) fds.push_back({r.err, POLLIN, 0}), owners.emplace_back(&r, true);
      }
      if (!fds.empty()) ::poll(fds.data(), fds.size(), 200);
      for (std::size_t i = 0; i < fds.size(); ++i)
        if ((fds[i].revents & (POLLIN | POLLHUP | POLLERR)) != 0) forward(*owners[i].first, owners[i].second, false);
      bool any_running = false;
      for (Rank& r : ranks) {
        if (!r.running) continue;
        if (::waitpid(r.pid, &r.status, WNOHANG) != r.pid) {
          any_running = true;
          continue;
        }
        r.running = false;
        const bool ok = WIFEXITED(r.status) && WEXITSTATUS(r.status) == 0;
        if (ok || failed_rank >= 0) continue;
        failed_rank = r.rank;
        failed_status = r.status;
        spdlog::error("launch: rank {} failed ({}); stopping the other ranks", r.rank, describe_status(r.status));
        stop_all(SIGTERM);
        if (!peers_failed) report_failure(attempt, r, a);
      }
      if (!any_running) break;
      // Once a second: has another host's launcher reported a failure of this attempt?
      if (!peers_failed && failed_rank < 0 && std::chrono::steady_clock::now() - last_look > std::chrono::seconds(1)) {
        last_look = std::chrono::steady_clock::now();
        if (o_.nnodes > 1 && store_->get(key("failed", attempt))) {
          peers_failed = true;
          spdlog::error("launch: another host reported a failure; stopping this host's ranks");
          stop_all(SIGTERM);
        }
      }
      if (stopping && std::chrono::steady_clock::now() - *stopping > std::chrono::seconds(o_.grace_seconds)) {
        spdlog::warn("launch: ranks still running {} s after SIGTERM: killing them", o_.grace_seconds);
        stop_all(SIGKILL);
        stopping = std::chrono::steady_clock::now() + std::chrono::hours(1);
      }
    }
    for (Rank& r : ranks)  // what the pipes still hold
      for (const bool is_err : {false, true}) forward(r, is_err, true);
    if (failed_rank >= 0) {
      if (o_.max_restarts == 0)
        spdlog::error("launch: rank {} failed first ({})", failed_rank, describe_status(failed_status));
      a.exit_code = exit_code_of(failed_status);
    } else if (peers_failed) {
      a.exit_code = 1;
    } else if (a.interrupted) {
      a.exit_code = 128 + SIGTERM;
    } else {
      a.succeeded = true;
    }
    return a;
  }

  // The first failure of an attempt anywhere is reported through the store, which makes its launcher decide.
  void report_failure(int attempt, const Rank& r, Attempt& a) {
    const std::string position = read_position(position_file(r.rank));
    const std::string where = position.empty() ? " before its first step" : " in " + position;
    a.cause = "rank " + std::to_string(r.rank) + " " + how_it_ended(r.status) + where;
    a.signature = how_it_ended(r.status) + where;
    if (store_->add(key("failures", attempt), 1) == 1) {
      a.reported = true;
      store_->set(key("failed", attempt), a.cause);
    }
  }

  // Whether the world starts again: not when the launcher was stopped, no restarts are left, the attempt failed
  // the same way as the one before (bad input, out of memory) or another host's launcher is gone. "restart", or
  // why not.
  std::string decide(int attempt, const Attempt& a) {
    if (o_.max_restarts == 0) return "";
    if (attempt >= o_.max_restarts) return "no restart left (--max-restarts " + std::to_string(o_.max_restarts) + ")";
    if (attempt > 0 && store_->get(key("signature", attempt - 1)) == a.signature)
      return "the attempt before failed the same way: not restarting";
    if (const std::string gone = silent_launchers(); !gone.empty())
      return "the launcher of host(s) " + gone + " is gone (no heartbeat for 3 s): not restarting";
    return "restart";
  }

  std::string silent_launchers() {
    if (o_.nnodes == 1) return "";
    std::vector<int64_t> before;
    for (int node = 0; node < o_.nnodes; ++node) before.push_back(store_->add(beat_key(node), 0));
    std::this_thread::sleep_for(std::chrono::seconds(3));
    std::string gone;
    for (int node = 0; node < o_.nnodes; ++node)
      if (store_->add(beat_key(node), 0) == before[static_cast<std::size_t>(node)])
        gone += (gone.empty() ? "" : ", ") + std::to_string(node);
    return gone;
  }

  // Host 0's launcher serves the store: it stays until every host's ranks have finished.
  int finish(int attempt) {
    store_->add(key("done", attempt), 1);
    if (o_.node_rank == 0) {
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(o_.timeout_seconds);
      while (store_->add(key("done", attempt), 0) < o_.nnodes && std::chrono::steady_clock::now() < deadline &&
             !store_->get(key("failed", attempt)))
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    spdlog::info("launch: all {} rank(s) on this host finished{}", o_.nproc,
                 attempt > 0 ? fmt::format(" after {} restart(s)", attempt) : "");
    return 0;
  }

  LaunchOptions o_;
  std::vector<std::string> program_;
  int world_size_ = 1;
  int threads_ = 1;
  dist::WorldConfig where_;
  std::unique_ptr<dist::AgentStore> store_;
  std::unique_ptr<LauncherBeat> beat_;
  std::string run_id_;
  fs::path positions_;
  std::vector<std::string> inherited_;
};

}  // namespace

int launch(const LaunchOptions& o, const std::vector<std::string>& command) {
  if (command.empty()) throw CLI::ValidationError("launch", "give the command to run after --");
  std::vector<std::string> program = command;
  // `ile launch -- ile run ...` runs this very ile, whether or not one is on PATH.
  if (program[0] == "ile") program[0] = fs::read_symlink("/proc/self/exe").string();
  if (o.node_rank >= o.nnodes)
    throw CLI::ValidationError("--node_rank", std::to_string(o.node_rank) + " is not below --nnodes " +
                                                  std::to_string(o.nnodes));
  if (o.nnodes > 1 && o.master_port == 0)
    throw CLI::ValidationError("--master_port", "several hosts must agree on a port: give --master_port");
  struct sigaction action{};
  action.sa_handler = remember_signal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);
  try {
    return Launcher(o, std::move(program)).run();
  } catch (const c10::Error& e) {
    throw std::runtime_error("launch: the launchers' store at " + o.master_addr + ":" + std::to_string(o.master_port) +
                             " failed (is host 0's launcher gone?): " + dist::error_text(e));
  }
}

namespace {

}  // namespace

void add_launch_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "launch",
      "start --nproc ranks of a command on this host, with torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK, "
      "MASTER_ADDR, MASTER_PORT, OMP_NUM_THREADS, TORCHELASTIC_RESTART_COUNT, TORCHELASTIC_RUN_ID, "
      "TORCHELASTIC_USE_AGENT_STORE), and start them all again when one fails (--max-restarts): "
      "ile launch --nproc 2 -- ile run ARGS...");
  auto o = std::make_shared<LaunchOptions>();
  auto words = std::make_shared<std::vector<std::string>>();
  command->add_option("--nproc", o->nproc, "ranks on this host")->check(count_within(1, 1024))->capture_default_str();
  command->add_option("--nnodes", o->nnodes, "hosts, each running one launcher")
      ->check(count_within(1, 4096))
      ->capture_default_str();
  command->add_option("--node_rank", o->node_rank, "this host's index, 0 .. nnodes - 1; host 0 runs rank 0")
      ->check(count_within(0, 4095))
      ->capture_default_str();
  command->add_option("--master_addr", o->master_addr, "address of host 0, which serves the rendezvous")
      ->capture_default_str();
  command->add_option("--master_port", o->master_port,
                      "port of the rendezvous (0: a free port of this host, for one host only)")
      ->check(count_within(0, 65535))
      ->capture_default_str();
  command->add_option("--threads-per-rank", o->threads_per_rank,
                      "compute threads of each rank (0: this host's cores / nproc)")
      ->check(count_within(0, runtime::kMostThreads))
      ->capture_default_str();
  command->add_option("--grace", o->grace_seconds,
                      "seconds the other ranks get after SIGTERM (when one failed) before SIGKILL")
      ->check(count_within(0, 3600))
      ->capture_default_str();
  command->add_option("--max-restarts", o->max_restarts,
                      "when a rank fails, start every host's ranks again up to this many times (as torchrun); an ile "
                      "protocol then resumes its output.dir from the newest valid checkpoint. Not restarted: a "
                      "failure like the one before it (the same exit at the same step), or a host whose launcher is "
                      "gone")
      ->check(count_within(0, 1000))
      ->capture_default_str();
  command->add_option("--timeout", o->timeout_seconds,
                      "seconds the launchers of several hosts wait for each other (host 0's store, a restart)")
      ->check(count_within(1, 86400))
      ->capture_default_str();
  command->add_option("command", *words, "the command each rank runs, after --")->required();
  command->callback([o, words] {
    const int status = launch(*o, *words);
    if (status != 0) throw CLI::RuntimeError(status);
  });
}

}  // namespace ile::cli
