#include "commands.h"
#include "options.h"

#include "ile/dist/world.h"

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

struct LaunchOptions {
  int nproc = 1;
  int nnodes = 1;
  int node_rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 0;  // 0: a free port of this host (one host only)
  int threads_per_rank = 0;
  int grace_seconds = 10;
};

std::atomic<int> forwarded_signal{0};
void remember_signal(int signal) { forwarded_signal = signal; }

// One rank's child process and the pipes its stdout and stderr come through.
struct Rank {
  int rank = 0;
  pid_t pid = -1;
  int out = -1, err = -1;
  std::string out_tail, err_tail;  // a line not yet ended
  bool running = true;
  int status = 0;
};

void write_lines(int rank, std::string& tail, const char* data, std::size_t size, FILE* stream, bool flush_all) {
  tail.append(data, size);
  std::size_t start = 0;
  for (std::size_t end; (end = tail.find('\n', start)) != std::string::npos; start = end + 1)
    std::fprintf(stream, "[rank %d] %.*s\n", rank, static_cast<int>(end - start), tail.data() + start);
  tail.erase(0, start);
  if (flush_all && !tail.empty()) {
    std::fprintf(stream, "[rank %d] %s\n", rank, tail.c_str());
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
      write_lines(r.rank, tail, buffer, static_cast<std::size_t>(got), stream, false);
      if (!to_end) return;
    } else if (got < 0 && errno == EINTR) {
      if (!to_end) return;
    } else {
      write_lines(r.rank, tail, buffer, 0, stream, true);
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
  const pid_t parent = ::getpid();
  const pid_t pid = ::fork();
  if (pid == 0) {  // only async-signal-safe calls until exec
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);  // a launcher that dies leaves no orphan
    if (::getppid() != parent) ::_exit(127);
    ::setpgid(0, 0);  // its own process group, so that a signal reaches what the rank starts too
    ::dup2(out, STDOUT_FILENO);
    ::dup2(err, STDERR_FILENO);
    ::execvpe(argv[0], argv.data(), envp.data());
    const char message[] = "launch: cannot execute the command\n";
    (void)!::write(STDERR_FILENO, message, sizeof(message) - 1);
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

int launch(const LaunchOptions& o, const std::vector<std::string>& command) {
  if (command.empty()) throw CLI::ValidationError("launch", "give the command to run after --");
  std::vector<std::string> program = command;
  // `ile launch -- ile run ...` runs this very ile, whether or not one is on PATH.
  if (program[0] == "ile") program[0] = std::filesystem::read_symlink("/proc/self/exe").string();
  if (o.node_rank >= o.nnodes)
    throw CLI::ValidationError("--node_rank", std::to_string(o.node_rank) + " is not below --nnodes " +
                                                  std::to_string(o.nnodes));
  if (o.nnodes > 1 && o.master_port == 0)
    throw CLI::ValidationError("--master_port", "several hosts must agree on a port: give --master_port");
  const int port = o.master_port != 0 ? o.master_port : dist::free_port();
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const int threads = o.threads_per_rank > 0 ? o.threads_per_rank : std::max(1, cores / o.nproc);
  const int world_size = o.nproc * o.nnodes;
  spdlog::info("launch: ranks {}..{} of {} on this host, {} thread(s) each, rendezvous at {}:{}",
               o.node_rank * o.nproc, o.node_rank * o.nproc + o.nproc - 1, world_size, threads, o.master_addr, port);

  std::vector<std::string> inherited;
  const auto overridden = [](const std::string& entry) {
    for (const char* name : {"WORLD_SIZE=", "RANK=", "LOCAL_RANK=", "LOCAL_WORLD_SIZE=", "GROUP_RANK=",
                             "MASTER_ADDR=", "MASTER_PORT=", "OMP_NUM_THREADS="})
      if (entry.rfind(name, 0) == 0) return true;
    return false;
  };
  for (char** entry = environ; *entry != nullptr; ++entry)
    if (!overridden(*entry)) inherited.emplace_back(*entry);

  struct sigaction action{};
  action.sa_handler = remember_signal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);

  std::vector<Rank> ranks(static_cast<std::size_t>(o.nproc));
  for (int local = 0; local < o.nproc; ++local) {
    Rank& r = ranks[static_cast<std::size_t>(local)];
    r.rank = o.node_rank * o.nproc + local;
    int out[2], err[2];
    if (::pipe2(out, O_CLOEXEC) != 0 || ::pipe2(err, O_CLOEXEC) != 0)
      throw std::runtime_error(std::string("launch: pipe failed: ") + std::strerror(errno));
    std::vector<std::string> environment = inherited;
    environment.push_back("WORLD_SIZE=" + std::to_string(world_size));
    environment.push_back("RANK=" + std::to_string(r.rank));
    environment.push_back("LOCAL_RANK=" + std::to_string(local));
    environment.push_back("LOCAL_WORLD_SIZE=" + std::to_string(o.nproc));
    environment.push_back("GROUP_RANK=" + std::to_string(o.node_rank));
    environment.push_back("MASTER_ADDR=" + o.master_addr);
    environment.push_back("MASTER_PORT=" + std::to_string(port));
    environment.push_back("OMP_NUM_THREADS=" + std::to_string(threads));
    r.pid = spawn(program, environment, out[1], err[1]);
    ::close(out[1]);
    ::close(err[1]);
    r.out = out[0];
    r.err = err[0];
  }

  int failed_rank = -1, failed_status = 0;
  std::optional<std::chrono::steady_clock::time_point> stopping;  // when the survivors were told to stop
  const auto stop_all = [&](int signal) {
    for (const Rank& r : ranks)
      if (r.running) ::kill(-r.pid, signal);
  };
  for (;;) {
    if (const int signal = forwarded_signal.exchange(0); signal != 0) {
      spdlog::warn("launch: forwarding {} to every rank", strsignal(signal));
      stop_all(signal);
      if (!stopping) stopping = std::chrono::steady_clock::now();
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
      if (::waitpid(r.pid, &r.status, WNOHANG) == r.pid) {
        r.running = false;
        const bool ok = WIFEXITED(r.status) && WEXITSTATUS(r.status) == 0;
        if (!ok && failed_rank < 0) {
          failed_rank = r.rank;
          failed_status = r.status;
          spdlog::error("launch: rank {} failed ({}); stopping the other ranks", r.rank, describe_status(r.status));
          stop_all(SIGTERM);
          stopping = std::chrono::steady_clock::now();
        }
      } else {
        any_running = true;
      }
    }
    if (!any_running) break;
    if (stopping && std::chrono::steady_clock::now() - *stopping > std::chrono::seconds(o.grace_seconds)) {
      spdlog::warn("launch: ranks still running {} s after SIGTERM: killing them", o.grace_seconds);
      stop_all(SIGKILL);
      stopping = std::chrono::steady_clock::now() + std::chrono::hours(1);
    }
  }
  for (Rank& r : ranks)  // what the pipes still hold
    for (const bool is_err : {false, true}) forward(r, is_err, true);
  if (failed_rank >= 0) {
    spdlog::error("launch: rank {} failed first ({})", failed_rank, describe_status(failed_status));
    return WIFEXITED(failed_status) ? std::max(1, WEXITSTATUS(failed_status)) : 128 + WTERMSIG(failed_status);
  }
  spdlog::info("launch: all {} rank(s) on this host finished", o.nproc);
  return 0;
}

}  // namespace

void add_launch_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "launch",
      "start --nproc ranks of a command on this host, with torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK, "
      "MASTER_ADDR, MASTER_PORT, OMP_NUM_THREADS): ile launch --nproc 2 -- ile run ARGS...");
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
      ->check(count_within(0, 1024))
      ->capture_default_str();
  command->add_option("--grace", o->grace_seconds,
                      "seconds the other ranks get after SIGTERM (when one failed) before SIGKILL")
      ->check(count_within(0, 3600))
      ->capture_default_str();
  command->add_option("command", *words, "the command each rank runs, after --")->required();
  command->callback([o, words] {
    const int status = launch(*o, *words);
    if (status != 0) throw CLI::RuntimeError(status);
  });
}

}  // namespace ile::cli
