#include "bench_support.h"

#include "cli/options.h"

#include "ile/data/clock.h"
#include "ile/io/atomic_file.h"
#include "ile/io/recognizer.h"
#include "ile/runtime/threads.h"

#include <opencv2/imgproc.hpp>

#include <ATen/ATen.h>

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <thread>
#include <cstdio>
#include <cstdlib>
#include <stdexcept>

extern char** environ;

namespace ile::lab {

cv::Mat synthetic_view(int label, std::size_t index, int side, std::uint64_t seed) {
  cv::RNG rng(seed * 1000003ULL + static_cast<std::uint64_t>(label) * 7919ULL + index * 104729ULL + 1);
  cv::RNG label_rng(seed * 31ULL + static_cast<std::uint64_t>(label) + 17);
  const cv::Scalar object_colour(label_rng.uniform(0, 256), label_rng.uniform(0, 256), label_rng.uniform(0, 256));
  const int shape = label_rng.uniform(0, 3);
  cv::Mat image(side, side, CV_8UC3,
                cv::Scalar(rng.uniform(40, 200), rng.uniform(40, 200), rng.uniform(40, 200)));
  const cv::Point centre(side / 2 + rng.uniform(-side / 8, side / 8 + 1), side / 2 + rng.uniform(-side / 8, side / 8 + 1));
  const int radius = std::max(2, side / 5 + rng.uniform(-side / 16, side / 16 + 1));
  if (shape == 0)
    cv::circle(image, centre, radius, object_colour, cv::FILLED);
  else if (shape == 1)
    cv::rectangle(image, centre - cv::Point(radius, radius), centre + cv::Point(radius, radius), object_colour,
                  cv::FILLED);
  else
    cv::ellipse(image, centre, cv::Size(radius, radius / 2 + 1), rng.uniform(0, 180), 0, 360, object_colour,
                cv::FILLED);
  cv::Mat noise(side, side, CV_8UC3);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 24);
  image += noise;
  return image;
}

namespace {

io::OutputKind bench_json_output() {
  return {"a benchmark JSON", false, [](const std::filesystem::path& file) {
            try {
              const nlohmann::json json = io::read_json_file(file);
              return json.is_object() && json.contains("bench");
            } catch (const std::runtime_error&) {  // not JSON, or not a regular file: not a benchmark JSON
              return false;
            }
          },
          {}};
}

}  // namespace

void BenchJsonOut::add_options(CLI::App& command) {
  command.add_option("--out", out_, "write the figures as JSON (what scripts/readme_figures.sh reads)");
  cli::add_force_flag(command, force_);
}

void BenchJsonOut::stage() const {
  if (!out_.empty()) staged_.emplace(out_, bench_json_output(), force_);
}

void BenchJsonOut::write(nlohmann::json result, const std::string& bench) const {
  if (!staged_) return;
  result["bench"] = bench;
  io::write_file_atomically(staged_->path(), result.dump(2) + "\n");
  staged_->commit();
  std::printf("wrote %s\n", staged_->target().string().c_str());
}

std::string python_binary() {
  const char* python = std::getenv("ILE_PYTHON");
  return python != nullptr && *python != '\0' ? python : "/usr/bin/python3";
}

std::string source_dir() {
  const char* dir = std::getenv("ILE_SOURCE_DIR");
  return dir != nullptr && *dir != '\0' ? dir : ".";
}

CommandOutput run_command(const std::string& command) {
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) throw std::runtime_error("cannot start: " + command);
  CommandOutput result;
  char buffer[4096];
  while (std::fgets(buffer, sizeof buffer, pipe) != nullptr) result.output += buffer;
  const int status = pclose(pipe);
  result.status = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return result;
}

Competitors::Competitors(const std::string& load) {
  std::vector<std::string> kinds;
  if (load == "busy-thread") kinds = {"spin"};
  else if (load == "two-busy-threads") kinds = {"spin", "spin"};
  else if (load == "libtorch-job") kinds = {"torch"};
  else if (load != "alone") throw std::invalid_argument("no load named " + load);
  const std::string self = std::filesystem::read_symlink("/proc/self/exe").string();
  // A job that ignores the load spins as long as libgomp does by default: not under ile's bounded spinning.
  std::vector<std::string> environment{"GOMP_SPINCOUNT=" + std::to_string(runtime::kLibgompSpinCount)};
  for (char** entry = environ; *entry != nullptr; ++entry)
    if (std::string(*entry).rfind("GOMP_SPINCOUNT=", 0) != 0 && std::string(*entry).rfind("OMP_WAIT_POLICY=", 0) != 0)
      environment.emplace_back(*entry);
  std::vector<char*> envp;
  for (std::string& entry : environment) envp.push_back(entry.data());
  envp.push_back(nullptr);
  for (const std::string& kind : kinds) {
    const pid_t pid = fork();
    if (pid < 0) throw std::runtime_error("cannot fork a competitor process");
    if (pid == 0) {
      execle(self.c_str(), self.c_str(), "bench", "contention", "--competitor", kind.c_str(),
             static_cast<char*>(nullptr), envp.data());
      _exit(127);
    }
    pids_.push_back(pid);
  }
  // Let them start (and the LibTorch one reach its loop) before anything is timed.
  if (!pids_.empty()) std::this_thread::sleep_for(std::chrono::seconds(1));
}

Competitors::~Competitors() {
  for (const int pid : pids_) kill(pid, SIGKILL);
  for (const int pid : pids_) waitpid(pid, nullptr, 0);
}

void run_competitor(const std::string& kind) {
  prctl(PR_SET_PDEATHSIG, SIGKILL);
  if (kind == "torch") {
    at::set_num_threads(2);
    const at::Tensor a = at::rand({384, 384});
    at::Tensor sum = at::zeros({384, 384});
    for (;;) sum.add_(at::mm(a, a)).mul_(1e-3);
  }
  volatile std::uint64_t counter = 0;
  for (;;) counter = counter + 1;
}

Latencies classify_latencies(Recognizer& recognizer, const std::vector<cv::Mat>& images, int repeats,
                             std::chrono::duration<double> period) {
  const auto warm = std::chrono::steady_clock::now();
  for (std::size_t i = 0; seconds_since(warm) < 1.5; ++i) recognizer.classify(images[i % images.size()]);
  std::vector<double> latencies;
  const auto start = std::chrono::steady_clock::now();
  for (int r = 0; r < repeats; ++r) {
    const auto one = std::chrono::steady_clock::now();
    recognizer.classify(images[static_cast<std::size_t>(r) % images.size()]);
    latencies.push_back(seconds_since(one) * 1e3);
    std::this_thread::sleep_until(one + std::chrono::duration_cast<std::chrono::steady_clock::duration>(period));
  }
  const double total = seconds_since(start);
  std::sort(latencies.begin(), latencies.end());
  const auto percentile = [&](double p) {
    return latencies[std::min(latencies.size() - 1, static_cast<std::size_t>(p * latencies.size()))];
  };
  return {percentile(0.5), percentile(0.99), repeats / total, at::get_num_threads()};
}

}  // namespace ile::lab
