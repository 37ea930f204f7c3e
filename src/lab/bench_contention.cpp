// `ile bench contention`: how describing and a phase-2 SGD step slow down when other processes want the CPU.
// The command starts the competitors itself (busy single-thread loops, or a 2-thread LibTorch job that knows
// nothing of the others), measures each subject in its own process under each load, and prints rates as ratios
// to the same subject alone. OpenMP's wait policy is read when its runtime starts, so subjects that differ in it
// must be separate processes anyway.
#include "bench_commands.h"
#include "bench_support.h"
#include "cli/options.h"

#include "ile/descriptors/encoder_descriptor.h"
#include "ile/encoders/encoder.h"
#include "ile/encoders/preprocess.h"
#include "ile/io/atomic_file.h"
#include "ile/train/finetuner.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

namespace fs = std::filesystem;

struct ContentionBench {
  std::string arch = "mobilenet_v2";
  int size = 64;              // network input side
  int views = 64;             // described per call, as one batch of a run
  int train_batch = 32;       // views per SGD step
  double seconds = 3;         // each rate is taken over at least this long
  int python_iterations = 5;  // PyTorch's calls per figure (scripts/bench_encoder.py times a fixed count)
  bool python = true;
  std::vector<std::string> loads = {"busy-thread", "two-busy-threads", "libtorch-job"};
  // Environment settings of the OpenMP runtime, each a subject (libgomp reads them when it starts).
  std::vector<std::string> settings = {"GOMP_SPINCOUNT=0", "GOMP_SPINCOUNT=" + std::to_string(runtime::kSpinCount),
                                       "GOMP_SPINCOUNT=" + std::to_string(runtime::kLibgompSpinCount)};
  BenchJsonOut out;
  // Internal modes: --worker measures one subject and prints its JSON; --competitor runs one competitor.
  bool worker = false;
  int threads = 2;
  std::string competitor;
};

// A rate over at least `seconds` of calls to `call` (each doing `items`), after one warm-up call. With threads =
// auto the thread count follows the load between calls, as a run does between minibatches.
double rate(double seconds, int items, const std::function<void()>& call) {
  call();
  const auto start = std::chrono::steady_clock::now();
  int calls = 0;
  do {
    runtime::adapt_threads();
    call();
    ++calls;
  } while (seconds_since(start) < seconds);
  return items * calls / seconds_since(start);
}

void measure(const ContentionBench& b) {
  const int threads = runtime::configure_threads(b.threads);
  descriptors::EncoderConfig config;
  config.input_size = b.size;
  descriptors::EncoderDescriptor descriptor(b.arch, config);
  constexpr int kLabels = 4;
  std::vector<cv::Mat> views;
  std::vector<int64_t> labels;
  for (int i = 0; i < std::max(b.views, b.train_batch); ++i) {
    views.push_back(synthetic_view(i % kLabels, static_cast<std::size_t>(i), 128, 0));
    labels.push_back(i % kLabels);
  }
  const std::vector<cv::Mat> described(views.begin(), views.begin() + b.views);
  const double describe = rate(b.seconds, b.views, [&] { descriptor.describe(described); });

  const std::vector<cv::Mat> trained(views.begin(), views.begin() + b.train_batch);
  const at::Tensor inputs = encoders::to_input_batch(trained, b.size, config.channels_last);
  const at::Tensor targets = torch::tensor(std::vector<int64_t>(labels.begin(), labels.begin() + b.train_batch));
  descriptor.encoder().set_num_classes(kLabels);
  train::FinetuneConfig finetune;
  finetune.head_epochs = 0;
  finetune.all_epochs = 1;
  finetune.batch_size = b.train_batch;
  train::TwoPhaseFinetuner finetuner(descriptor, finetune);
  const double step = rate(b.seconds, b.train_batch, [&] { finetuner.train_all(inputs, targets); });
  const nlohmann::json result = {{"describe", describe}, {"step", step}, {"threads_at_start", threads},
                                 {"threads_at_end", at::get_num_threads()},
                                 {"openmp_wait", runtime::openmp_wait_summary()}};
  std::printf("%s\n", result.dump().c_str());
}

struct Subject {
  std::string name;
  std::function<std::string()> command;  // prints {"describe": img/s, "step": img/s}
};

std::vector<Subject> subjects(const ContentionBench& b) {
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  std::ostringstream shape;
  shape << " --arch " << b.arch << " --size " << b.size << " --views " << b.views << " --train-batch "
        << b.train_batch << " --seconds " << b.seconds;
  // Each subject under its own OpenMP wait settings only: this process runs under ile's.
  const std::string clean = "env -u GOMP_SPINCOUNT -u OMP_WAIT_POLICY ";
  const std::string worker = self + " bench contention --worker" + shape.str();
  // This process runs under ile's own wait, as the default subject does.
  const std::string ile_default = "ile, 2 threads (default: " + runtime::openmp_wait_summary() + ")";
  std::vector<Subject> list = {
      {ile_default, [=] { return clean + worker + " --threads 2"; }},
      {"ile, 2 threads, OMP_WAIT_POLICY=PASSIVE",
       [=] { return clean + "OMP_WAIT_POLICY=PASSIVE " + worker + " --threads 2"; }},
      {"ile, threads auto", [=] { return clean + worker + " --threads auto"; }}};
  for (const std::string& setting : b.settings)
    list.push_back({"ile, 2 threads, " + setting, [=] { return clean + setting + " " + worker + " --threads 2"; }});
  if (b.python) {
    const std::string script = source_dir() + "/scripts/bench_encoder.py";
    const std::string common = clean + runtime::malloc_environment() + " " + python_binary() + " " + script + " --arch " + b.arch +
                               " --size " + std::to_string(b.size) + " --threads 2 --iterations " +
                               std::to_string(b.python_iterations) + " --batch ";
    list.push_back({"PyTorch eager, 2 threads", [=] {
                      // Describe and step as two calls, each with its own batch; one JSON line combining both.
                      return "{ " + common + std::to_string(b.views) + " --measures eager_channels_last_inference && " +
                             common + std::to_string(b.train_batch) + " --measures eager_channels_last_train; }";
                    }});
  }
  return list;
}

// {"describe", "step"} from a subject's output (PyTorch's two JSON lines, or ile's one).
std::map<std::string, double> read_rates(const std::string& command, const std::string& output) {
  std::map<std::string, double> rates;
  std::istringstream lines(output);
  std::string line;
  while (std::getline(lines, line)) {
    const nlohmann::json figures = nlohmann::json::parse(line, nullptr, false);
    if (!figures.is_object()) continue;
    for (const auto& [key, name] : std::map<std::string, std::string>{{"describe", "describe"},
                                                                     {"step", "step"},
                                                                     {"eager_channels_last_inference", "describe"},
                                                                     {"eager_channels_last_train", "step"}})
      if (figures.contains(key) && figures[key].is_number()) rates[name] = figures[key].get<double>();
  }
  if (rates.size() != 2)
    throw std::runtime_error("bench contention: no figures from " + command + "; its output:\n" + output);
  return rates;
}

// The threads an ile subject ran with at its start and end ({} for PyTorch's), from its JSON line.
nlohmann::json read_threads(const std::string& output) {
  std::istringstream lines(output);
  for (std::string line; std::getline(lines, line);) {
    const nlohmann::json figures = nlohmann::json::parse(line, nullptr, false);
    if (figures.is_object() && figures.contains("threads_at_start"))
      return {{"threads_at_start", figures["threads_at_start"]}, {"threads_at_end", figures["threads_at_end"]},
              {"openmp_wait", figures["openmp_wait"]}};
  }
  return nlohmann::json::object();
}

void bench_contention(const ContentionBench& b) {
  b.out.stage();
  std::vector<std::string> loads = {"alone"};
  loads.insert(loads.end(), b.loads.begin(), b.loads.end());
  const std::vector<Subject> list = subjects(b);
  std::map<std::string, std::map<std::string, std::map<std::string, double>>> rates;  // load, subject, what
  std::map<std::string, std::map<std::string, nlohmann::json>> threads;                // load, subject
  for (std::size_t l = 0; l < loads.size(); ++l) {
    const Competitors competitors(loads[l]);
    std::vector<Subject> order = list;
    if (l % 2 == 1) std::reverse(order.begin(), order.end());  // neither side always goes first
    for (const Subject& subject : order) {
      const std::string command = subject.command();
      const CommandOutput result = run_command(command + " 2>&1");
      if (result.status != 0)
        throw std::runtime_error("bench contention: " + command + " failed:\n" + result.output);
      rates[loads[l]][subject.name] = read_rates(command, result.output);
      threads[loads[l]][subject.name] = read_threads(result.output);
      spdlog::info("{}: {}: describe {:.1f} img/s, step {:.1f} img/s", loads[l], subject.name,
                   rates[loads[l]][subject.name]["describe"], rates[loads[l]][subject.name]["step"]);
    }
  }
  std::printf("%s at %d px on %u cores: describe %d views per call, SGD steps of %d views; each rate over >= %.1f s\n",
              b.arch.c_str(), b.size, std::thread::hardware_concurrency(), b.views, b.train_batch, b.seconds);
  std::printf("| load | subject | describe img/s | ratio to alone | step img/s | ratio to alone |\n"
              "|---|---|---:|---:|---:|---:|\n");
  nlohmann::json out = {{"arch", b.arch}, {"size", b.size}, {"views", b.views}, {"train_batch", b.train_batch}};
  for (const std::string& load : loads)
    for (const Subject& subject : list) {
      const auto& r = rates[load][subject.name];
      const auto& alone = rates["alone"][subject.name];
      const double describe_ratio = r.at("describe") / alone.at("describe");
      const double step_ratio = r.at("step") / alone.at("step");
      std::printf("| %s | %s | %.1f | %.2f | %.1f | %.2f |\n", load.c_str(), subject.name.c_str(), r.at("describe"),
                  describe_ratio, r.at("step"), step_ratio);
      out["loads"][load][subject.name] = {{"describe", r.at("describe")}, {"step", r.at("step")},
                                          {"describe_ratio", describe_ratio}, {"step_ratio", step_ratio}};
      out["loads"][load][subject.name].update(threads[load][subject.name]);
    }
  b.out.write(out, "contention");
}

}  // namespace

void add_contention_benchmark(CLI::App& bench) {
  auto* command = bench.add_subcommand(
      "contention", "describe and phase-2 rates with other CPU-bound processes running, as ratios to alone");
  auto b = std::make_shared<ContentionBench>();
  command->add_option("--arch", b->arch, "mobilenet_v2, resnet50 or vgg16")
      ->check(CLI::IsMember(encoders::encoder_archs()))
      ->capture_default_str();
  command->add_option("--size", b->size, "network input side in pixels")->check(count_within(32, 1024))->capture_default_str();
  command->add_option("--views", b->views, "views described per call")->check(count_within(1, 1e5))->capture_default_str();
  command->add_option("--train-batch", b->train_batch, "views per SGD step")->check(count_within(2, 4096))->capture_default_str();
  command->add_option("--seconds", b->seconds, "each rate is taken over at least this long")
      ->check(within(0, 3600, "("))
      ->capture_default_str();
  command->add_option("--python", b->python, "also PyTorch eager under the same loads (scripts/bench_encoder.py)")
      ->capture_default_str();
  command->add_option("--python-iterations", b->python_iterations, "PyTorch's timed calls per figure")
      ->check(count_within(1, 1e6))
      ->capture_default_str();
  command->add_option("--loads", b->loads,
                      std::string("competitor loads besides alone: ") + kLoadsHelp)
      ->delimiter(',')
      ->check(CLI::IsMember({"busy-thread", "two-busy-threads", "libtorch-job"}))
      ->capture_default_str();
  command->add_option("--settings", b->settings,
                      "environment settings, each a subject of ile at 2 threads: GOMP_SPINCOUNT=N (libgomp's own "
                      "default is " + std::to_string(runtime::kLibgompSpinCount) + " when OMP_WAIT_POLICY is unset, ile's " +
                      std::to_string(runtime::kSpinCount) +
                      ", and a setting given holds under load too, where ile's default spins " +
                      std::to_string(runtime::kShortSpinCount) +
                      " times; 0 is the passive policy), OMP_PROC_BIND=true (threads pinned), ...")
      ->delimiter(',')
      ->check(CLI::Validator(
          [](const std::string& setting) {
            static const std::regex kSetting("[A-Z][A-Z0-9_]*=[A-Za-z0-9_.]+");
            return std::regex_match(setting, kSetting) ? std::string()
                                                       : "expected NAME=VALUE (capitals, then letters, digits, _ .)";
          },
          "NAME=VALUE"))
      ->capture_default_str();
  b->out.add_options(*command);
  command->add_flag("--worker", b->worker, "(internal) measure one subject and print its JSON");
  add_threads_option(*command, b->threads)->default_val(2);
  command->add_option("--competitor", b->competitor, "(internal) be a competitor: spin or torch")
      ->check(CLI::IsMember({"spin", "torch"}));
  command->callback([b] {
    if (!b->competitor.empty()) run_competitor(b->competitor);
    if (b->worker) return measure(*b);
    bench_contention(*b);
  });
}

}  // namespace ile::lab
