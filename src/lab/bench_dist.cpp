// `ile bench dist`: what data parallelism costs and gains here. Gloo's all-reduce of whole networks' gradients
// on loopback; phase 2 on 1 rank x 2 threads against 2 ranks x 1 thread (same run, alternating) and what
// SyncBatchNorm adds, broken down into its compute on one rank, the latency of its small all-reduces and the
// time they wait inside phase 2; phase-2 steps on the smaller slices that more machines give each rank; and from
// those, with a stated network model, the faithful CORe50 run's hours on N machines.
#include "bench_commands.h"
#include "bench_support.h"
#include "cli/distributed.h"
#include "cli/options.h"

#include "ile/descriptors/encoder_descriptor.h"
#include "ile/encoders/encoder.h"
#include "ile/encoders/preprocess.h"
#include "ile/io/atomic_file.h"
#include "ile/train/finetuner.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

// SyncBatchNorm's cost is what this bench is about: the encoders with BatchNorm layers (vgg16 has none).
const std::vector<std::string> kBatchNormArchs = {"mobilenet_v2", "resnet50"};

namespace fs = std::filesystem;

struct DistBench {
  std::string arch = "mobilenet_v2";
  int size = 64;            // network input side
  int views = 256;          // stored views phase 2 trains on
  int epochs = 2;           // phase-2 epochs per measurement
  int train_batch = 32;     // views per SGD step
  int repeats = 2;          // rounds of the phase-2 measurements, alternating their order
  int allreduce_repeats = 5;
  int small_repeats = 500;   // all-reduces of SyncBatchNorm's size in the tight loop
  int compute_repeats = 10;  // SyncBatchNorm's compute against BatchNorm2d's, alternating
  fs::path projection;      // `ile bench project-core50 --out` JSON of the run to project onto N machines
  double latency_us = 100;  // per message, in the network model of the projection
  int classes = 50;         // head size of the projected run's network (CORe50: 50)
  BenchJsonOut out;
  // --worker: one measurement of phase 2 on the world from the environment; rank 0 prints it as JSON.
  bool worker = false;
  bool sync_batchnorm = true;
  bool overlap_gradients = true;
  bool link_figures = false;  // (with --worker) also time the gradient and small all-reduces on this world
  int threads = 0;
  std::string hosts = "loopback";  // or netns: two namespaces joined by a shaped veth link
  fs::path netns_script = "scripts/netns_hosts.sh";
  std::vector<std::string> rates = {"1gbit", "10gbit"};
};

double median(std::vector<double> values) {
  std::sort(values.begin(), values.end());
  return values[values.size() / 2];
}

int64_t parameter_count(const std::string& arch, int64_t classes) {
  encoders::EncoderOptions options;
  options.num_classes = classes;
  int64_t count = 0;
  for (const at::Tensor& p : encoders::make_encoder(arch, options)->parameters()) count += p.numel();
  return count;
}

// How many BatchNorm layers `arch` has, and their channels in all.
std::pair<int64_t, int64_t> batch_norm_layers(const std::string& arch) {
  int64_t layers = 0, channels = 0;
  for (const auto& module : encoders::make_encoder(arch)->modules(false))
    if (const auto* norm = module->as<encoders::SyncableBatchNorm2dImpl>()) ++layers, channels += norm->features;
  return {layers, channels};
}

// Median seconds of one all-reduce of `floats` floats on `world` (every rank calls it).
double allreduce_seconds(dist::World& world, int64_t floats, int repeats) {
  std::vector<at::Tensor> tensors{torch::ones({floats})};
  std::vector<double> seconds;
  for (int i = 0; i <= repeats; ++i) {  // the first is a warm-up
    const auto start = std::chrono::steady_clock::now();
    world.all_reduce_sum(tensors, "the benchmark tensor");
    if (i > 0) seconds.push_back(seconds_since(start));
  }
  return median(seconds);
}

// The same between two ranks that are threads of this process, on loopback.
double allreduce_seconds(int64_t floats, int repeats) {
  const int port = dist::free_port();
  auto rank = [&](int r) {
    dist::WorldConfig config;
    config.world_size = 2;
    config.rank = r;
    config.master_port = port;
    config.timeout_seconds = 120;
    return allreduce_seconds(*dist::connect(config), floats, repeats);
  };
  auto other = std::async(std::launch::async, rank, 1);
  const double mine = rank(0);
  other.get();
  return mine;
}

// SyncBatchNorm's channel counts in the tight-loop table.
const std::vector<int64_t> kSmallChannels = {32, 96, 320, 1280};

// Median seconds of one forward and backward of `b.arch` in training on `views` views at 1 thread (one rank's
// share), with SyncBatchNorm's autograd function over a world of one (no communication: its compute alone) and
// with BatchNorm2d's kernel, alternating.
std::pair<double, double> batch_norm_compute_seconds(const DistBench& b, int64_t views, int repeats) {
  encoders::EncoderOptions options;
  options.num_classes = 4;
  const encoders::Encoder encoder = encoders::make_encoder(b.arch, options);
  encoder->train();
  const at::Tensor input = torch::randn({views, 3, b.size, b.size}).contiguous(at::MemoryFormat::ChannelsLast);
  const encoders::StatisticsReducer one_rank = [](at::Tensor&) {};
  const auto step = [&](const encoders::StatisticsReducer* reducer) {
    encoder->set_batch_norm_reducer(reducer);
    encoder->zero_grad();
    const auto start = std::chrono::steady_clock::now();
    encoder->forward(input).sum().backward();
    return seconds_since(start);
  };
  std::vector<double> synced, plain;
  for (int i = 0; i <= repeats; ++i) {  // the first round is a warm-up
    double s = 0, p = 0;
    if (i % 2 == 0) {
      s = step(&one_rank);
      p = step(nullptr);
    } else {
      p = step(nullptr);
      s = step(&one_rank);
    }
    if (i > 0) synced.push_back(s), plain.push_back(p);
  }
  encoder->set_batch_norm_reducer(nullptr);
  return {median(synced), median(plain)};
}

void phase2_worker(const DistBench& b) {
  const std::unique_ptr<dist::World> world = dist::connect(dist::from_environment({}));
  const int threads = runtime::configure_threads(b.threads);
  nlohmann::json link;
  if (b.link_figures) {
    link["gradient_floats"] = parameter_count(b.arch, 1000);
    link["gradient_seconds"] = allreduce_seconds(*world, link["gradient_floats"].get<int64_t>(), b.allreduce_repeats);
    for (const int64_t channels : kSmallChannels)
      link["small_seconds"][std::to_string(channels)] = allreduce_seconds(*world, 2 * channels, b.small_repeats);
  }
  descriptors::EncoderConfig encoder_config;
  encoder_config.input_size = b.size;
  descriptors::EncoderDescriptor descriptor(b.arch, encoder_config);
  constexpr int kLabels = 4;
  std::vector<cv::Mat> views;
  std::vector<int64_t> labels;
  for (int i = 0; i < b.views; ++i) {
    views.push_back(synthetic_view(i % kLabels, static_cast<std::size_t>(i), 128, 0));
    labels.push_back(i % kLabels);
  }
  const at::Tensor inputs = encoders::to_input_batch(views, b.size, encoder_config.channels_last);
  const at::Tensor targets = torch::tensor(labels, torch::kLong);
  descriptor.encoder().set_num_classes(kLabels);
  train::FinetuneConfig finetune;
  finetune.head_epochs = 0;
  finetune.all_epochs = b.epochs;
  finetune.batch_size = b.train_batch;
  finetune.sync_batchnorm = b.sync_batchnorm;
  finetune.overlap_gradients = b.overlap_gradients;
  train::TwoPhaseFinetuner finetuner(descriptor, finetune, *world);
  const auto start = std::chrono::steady_clock::now();
  finetuner.train_all(inputs, targets);
  const double seconds = seconds_since(start);
  const train::FinetuneTimings& timings = finetuner.last_timings();
  if (!world->is_root()) return;
  const int64_t steps = b.epochs * static_cast<int64_t>(finetuner.epoch_batches(b.views).size());
  const nlohmann::json result = {{"ranks", world->size()}, {"threads", threads},
                                 {"train_batch", b.train_batch}, {"sync_batchnorm", b.sync_batchnorm},
                                 {"views", b.views},             {"epochs", b.epochs},
                                 {"seconds", seconds},           {"steps", steps},
                                 {"images_per_second", b.views * b.epochs / seconds},
                                 {"batch_norm_sync_seconds", timings.batch_norm_sync},
                                 {"batch_norm_syncs", timings.batch_norm_syncs},
                                 {"overlap_gradients", b.overlap_gradients},
                                 {"gradient_sync_seconds", timings.gradient_sync},
                                 {"gradient_syncs", timings.gradient_syncs},
                                 {"link", link}};
  std::printf("%s\n", result.dump().c_str());
}

// The last JSON line a worker printed (rank 0's), without the launcher's "[rank 0] " prefix; "" when none.
std::string worker_figures(const std::string& output) {
  std::istringstream lines(output);
  std::string line, figures;
  while (std::getline(lines, line)) {
    if (line.rfind("[rank 0] ", 0) == 0) line.erase(0, 9);
    if (line.rfind('{', 0) == 0) figures = line;
  }
  return figures;
}

// Runs one worker (through `ile launch` for several ranks) and returns rank 0's JSON.
nlohmann::json run_worker(const DistBench& b, int ranks, int threads, int train_batch, bool sync,
                          bool overlap = true) {
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  const std::string worker = self + " bench dist --worker --arch " + b.arch + " --size " + std::to_string(b.size) +
                             " --views " + std::to_string(b.views) + " --epochs " + std::to_string(b.epochs) +
                             " --train-batch " + std::to_string(train_batch) + " --sync-batchnorm " +
                             (sync ? "true" : "false") + " --overlap-gradients " + (overlap ? "true" : "false");
  const std::string command =
      ranks == 1 ? worker + " --threads " + std::to_string(threads)
                 : self + " launch --nproc " + std::to_string(ranks) + " --threads-per-rank " +
                       std::to_string(threads) + " -- " + worker;
  const auto [status, output] = run_command(command + " 2>&1");
  const std::string figures = worker_figures(output);
  if (status != 0 || figures.empty())
    throw std::runtime_error("bench dist: the worker failed (" + command + "):\n" + output);
  return nlohmann::json::parse(figures);
}

// The projection's network model: seconds of a ring all-reduce of `bytes` over `ranks` at `bytes_per_second`
// with `latency` per message.
double ring_allreduce_seconds(double bytes, double ranks, double bytes_per_second, double latency) {
  return 2 * (ranks - 1) / ranks * bytes / bytes_per_second + 2 * (ranks - 1) * latency;
}

// tc's rate ("1gbit", "10gbit", "500mbit") in bits per second.
double rate_bits_per_second(const std::string& rate) {
  std::size_t digits = 0;
  const double value = std::stod(rate, &digits);
  const std::string unit = rate.substr(digits);
  if (unit == "gbit") return value * 1e9;
  if (unit == "mbit") return value * 1e6;
  throw std::invalid_argument("--rates: " + rate + ": expected a number and gbit or mbit, as 1gbit or 500mbit");
}

// A link measured between two hosts: the latency of one message (the smallest direct exchange) and the bandwidth
// that the gradient all-reduce gets once that latency is taken off.
struct MeasuredLink {
  double latency = 0, bytes_per_second = 0;
};

// One worker on each of two network namespaces joined by a link shaped to `rate`, one rank each, pinned to cores 0
// and 1; returns rank 0's JSON.
nlohmann::json run_on_hosts(const DistBench& b, const std::string& name, const std::string& rate) {
  const std::string script = b.netns_script.string();
  const std::string self = fs::read_symlink("/proc/self/exe").string();
  const auto shaped = run_command(script + " shape " + name + " " + rate + " 2>&1");
  if (shaped.status != 0) throw std::runtime_error("bench dist: " + script + " shape failed:\n" + shaped.output);
  const auto rank = [&](int r) {
    return run_command(script + " exec " + name + " " + std::to_string(r) + " " + std::to_string(r) +
                       " env WORLD_SIZE=2 RANK=" + std::to_string(r) + " MASTER_ADDR=10.231.0.1 MASTER_PORT=29500 " +
                       self + " bench dist --worker --link-figures --threads 1 --arch " + b.arch + " --size " +
                       std::to_string(b.size) + " --views " + std::to_string(b.views) + " --epochs " +
                       std::to_string(b.epochs) + " --train-batch " + std::to_string(b.train_batch) +
                       " --allreduce-repeats " + std::to_string(b.allreduce_repeats) + " --small-repeats " +
                       std::to_string(b.small_repeats) + " 2>&1");
  };
  auto other = std::async(std::launch::async, rank, 1);
  const CommandOutput root = rank(0);
  const CommandOutput peer = other.get();
  const std::string figures = worker_figures(root.output);
  if (root.status != 0 || peer.status != 0 || figures.empty())
    throw std::runtime_error("bench dist: the ranks over the " + rate + " link failed:\nrank 0: " + root.output +
                             "\nrank 1: " + peer.output);
  return nlohmann::json::parse(figures);
}

// --hosts netns: the gradient all-reduce, the small all-reduce and phase-2 steps across each shaped link, beside
// what the projection's model predicts for that link (from its nominal rate, --latency-us, and this run's
// loopback figures for phase 2's compute).
std::map<std::string, MeasuredLink> bench_links(const DistBench& b, const nlohmann::json& loopback,
                                                int64_t bn_layers, nlohmann::json& out) {
  if (!fs::exists(b.netns_script))
    throw std::runtime_error("bench dist --hosts netns: " + b.netns_script.string() +
                             " does not exist (run from the source folder, or name it with --netns-script)");
  const std::string name = "ilebench";
  const auto made = run_command(b.netns_script.string() + " up " + name + " " + b.rates.front() + " 2>&1");
  if (made.status != 0) throw std::runtime_error("bench dist --hosts netns: " + made.output);
  struct Removal {
    std::string command;
    ~Removal() { run_command(command); }
  } removal{b.netns_script.string() + " down " + name + " 2>&1"};

  const double latency = b.latency_us * 1e-6;
  const double loopback_gradient = loopback.at("gradient_seconds").get<double>();
  const double loopback_small = loopback.at("small_seconds").at("32").get<double>();
  const double loopback_step = loopback.at("step_seconds").get<double>();
  const double gradient_bytes = 4.0 * loopback.at("gradient_floats").get<double>();
  std::printf("across a veth link between two network namespaces, shaped by tc tbf, 1 rank x 1 thread on each "
              "(own core), %s at %d px, SyncBatchNorm; model: the projection's (nominal rate, %.0f us per message), "
              "phase 2 = this run's loopback step + what the model adds over loopback's measured all-reduces\n",
              b.arch.c_str(), b.size, b.latency_us);
  std::printf("| link | gradient all-reduce ms, measured | model | small all-reduce us (C = 32), measured | model | "
              "phase-2 step ms, measured | model |\n|---|---:|---:|---:|---:|---:|---:|\n");
  std::printf("| loopback | %.1f | | %.0f | | %.1f | |\n", 1e3 * loopback_gradient, 1e6 * loopback_small,
              1e3 * loopback_step);
  std::map<std::string, MeasuredLink> measured;
  for (const std::string& rate : b.rates) {
    spdlog::info("bench dist: two hosts over a {} link", rate);
    const nlohmann::json r = run_on_hosts(b, name, rate);
    const double bytes_per_second = rate_bits_per_second(rate) / 8;
    const double gradient = r.at("link").at("gradient_seconds").get<double>();
    const double small = r.at("link").at("small_seconds").at("32").get<double>();
    const double step = r.at("seconds").get<double>() / r.at("steps").get<double>();
    const double model_gradient = ring_allreduce_seconds(gradient_bytes, 2, bytes_per_second, latency);
    const double model_small = latency + 2 * 32 * 4 / bytes_per_second;
    const double model_step = loopback_step + (model_gradient - loopback_gradient) +
                              2.0 * static_cast<double>(bn_layers) * (model_small - loopback_small);
    std::printf("| %s | %.1f | %.1f | %.0f | %.0f | %.1f | %.1f |\n", rate.c_str(), 1e3 * gradient,
                1e3 * model_gradient, 1e6 * small, 1e6 * model_small, 1e3 * step, 1e3 * model_step);
    MeasuredLink link;
    link.latency = small;
    link.bytes_per_second = gradient_bytes / std::max(1e-9, gradient - 2 * small);
    measured[rate] = link;
    out["links"][rate] = {{"gradient_seconds", gradient},         {"model_gradient_seconds", model_gradient},
                          {"small_seconds", r.at("link").at("small_seconds")},
                          {"model_small_seconds", model_small},   {"step_seconds", step},
                          {"model_step_seconds", model_step},     {"latency_seconds", link.latency},
                          {"bytes_per_second", link.bytes_per_second}};
  }
  return measured;
}

void bench_dist(const DistBench& b) {
  b.out.stage();
  runtime::configure_threads(0);
  nlohmann::json out = {{"arch", b.arch},   {"size", b.size},   {"views", b.views},
                        {"epochs", b.epochs}, {"train_batch", b.train_batch}};

  std::printf("Gloo all-reduce of a network's gradients, 2 ranks on 127.0.0.1 (median of %d)\n",
              b.allreduce_repeats);
  std::printf("| network | floats | ms | GB/s on the wire |\n|---|---:|---:|---:|\n");
  for (const std::string& arch : kBatchNormArchs) {
    const int64_t floats = parameter_count(arch, 1000);
    const double seconds = allreduce_seconds(floats, b.allreduce_repeats);
    // A 2-rank ring sends each rank's half once each way: bytes x 2 (N - 1) / N on the wire per rank.
    const double wire_gb_per_s = 4.0 * static_cast<double>(floats) / seconds / 1e9;
    std::printf("| %s | %lld | %.1f | %.2f |\n", arch.c_str(), static_cast<long long>(floats), seconds * 1e3,
                wire_gb_per_s);
    out["allreduce"][arch] = {{"floats", floats}, {"seconds", seconds}};
  }

  spdlog::info("phase 2: {} views at {} px, {} epochs, {} round(s) alternating", b.views, b.size, b.epochs,
               b.repeats);
  std::map<std::string, std::vector<double>> rates, step_seconds;
  std::vector<double> sync_wait_seconds;  // per BatchNorm all-reduce inside phase 2, rank 0's
  std::map<std::string, std::vector<double>> exposed_seconds;  // of the gradient all-reduce per step, rank 0's
  const std::vector<int> slices = {b.train_batch / 2, b.train_batch / 4, b.train_batch / 8};
  for (int round = 0; round < b.repeats; ++round) {
    std::vector<std::pair<std::string, std::function<nlohmann::json()>>> runs = {
        {"1 rank x 2 threads", [&] { return run_worker(b, 1, 2, b.train_batch, true); }},
        {"2 ranks x 1 thread, SyncBatchNorm", [&] { return run_worker(b, 2, 1, b.train_batch, true); }},
        {"2 ranks x 1 thread, per-rank BatchNorm", [&] { return run_worker(b, 2, 1, b.train_batch, false); }},
        {"2 ranks x 1 thread, SyncBatchNorm, gradients after backward",
         [&] { return run_worker(b, 2, 1, b.train_batch, true, false); }}};
    for (int slice : slices)
      if (slice >= 2)
        runs.push_back({"slice " + std::to_string(slice), [&, slice] { return run_worker(b, 1, 2, slice, true); }});
    if (round % 2 == 1) std::reverse(runs.begin(), runs.end());
    for (const auto& [name, run] : runs) {
      const nlohmann::json r = run();
      rates[name].push_back(r["images_per_second"].get<double>());
      step_seconds[name].push_back(r["seconds"].get<double>() / r["steps"].get<double>());
      if (r["gradient_syncs"].get<int64_t>() > 0)
        exposed_seconds[name].push_back(r["gradient_sync_seconds"].get<double>() / r["gradient_syncs"].get<double>());
      if (r["batch_norm_syncs"].get<int64_t>() > 0 && r["overlap_gradients"].get<bool>())
        sync_wait_seconds.push_back(r["batch_norm_sync_seconds"].get<double>() / r["batch_norm_syncs"].get<double>());
      spdlog::info("round {}: {}: {:.1f} img/s", round + 1, name, rates[name].back());
    }
  }
  const double one = median(rates["1 rank x 2 threads"]);
  const double synced = median(rates["2 ranks x 1 thread, SyncBatchNorm"]);
  const double unsynced = median(rates["2 ranks x 1 thread, per-rank BatchNorm"]);
  std::printf("phase 2 on this machine (%s at %d px, %d views, batch %d, median of %d rounds)\n", b.arch.c_str(),
              b.size, b.views, b.train_batch, b.repeats);
  std::printf("| layout | img/s | ratio to 1 x 2 |\n|---|---:|---:|\n");
  std::printf("| 1 rank x 2 threads | %.1f | 1.00 |\n", one);
  std::printf("| 2 ranks x 1 thread, SyncBatchNorm | %.1f | %.2f |\n", synced, synced / one);
  std::printf("| 2 ranks x 1 thread, per-rank BatchNorm | %.1f | %.2f |\n", unsynced, unsynced / one);
  const double after_backward = median(rates["2 ranks x 1 thread, SyncBatchNorm, gradients after backward"]);
  const double exposed_overlapped = median(exposed_seconds["2 ranks x 1 thread, SyncBatchNorm"]);
  const double exposed_after = median(exposed_seconds["2 ranks x 1 thread, SyncBatchNorm, gradients after backward"]);
  std::printf("the gradient all-reduce on 2 ranks x 1 thread, SyncBatchNorm (buckets of %lld MiB, the first %lld)\n",
              static_cast<long long>(dist::GradientReducer::kGradientBucketBytes >> 20),
              static_cast<long long>(dist::GradientReducer::kFirstBucketBytes >> 20));
  std::printf("| started | img/s | exposed communication, ms per step |\n|---|---:|---:|\n");
  std::printf("| during backward, bucket by bucket (default) | %.1f | %.1f |\n", synced, 1e3 * exposed_overlapped);
  std::printf("| after backward | %.1f | %.1f |\n", after_backward, 1e3 * exposed_after);
  const double sync_cost = unsynced / synced - 1;
  const auto [bn_layers, bn_channels] = batch_norm_layers(b.arch);
  const double sync_step_seconds = b.train_batch / synced - b.train_batch / unsynced;
  const double step_unsynced = b.train_batch / unsynced;
  const auto [compute_synced, compute_plain] = batch_norm_compute_seconds(b, b.train_batch / 2, b.compute_repeats);
  const double compute = compute_synced - compute_plain;
  const double inside = median(sync_wait_seconds);
  const double reductions = 2.0 * static_cast<double>(bn_layers) * inside;
  std::printf("SyncBatchNorm costs %.1f%% of phase 2's time on 2 ranks here: %.1f ms per step of %.1f ms, of which\n",
              100 * sync_cost, 1e3 * sync_step_seconds, 1e3 * step_unsynced);
  std::printf("| part | ms per step | share of the step without it |\n|---|---:|---:|\n");
  std::printf("| its compute: forward and backward of one rank's %d views, SyncBatchNorm's function with no "
              "communication against BatchNorm2d (1 thread, median of %d) | %.1f | %.1f %% |\n",
              b.train_batch / 2, b.compute_repeats, 1e3 * compute, 100 * compute / step_unsynced);
  std::printf("| its %lld small all-reduces (%lld layers, forward and backward), %.0f us each inside phase 2: "
              "latency and the wait for the other rank | %.1f | %.1f %% |\n",
              static_cast<long long>(2 * bn_layers), static_cast<long long>(bn_layers), 1e6 * inside,
              1e3 * reductions, 100 * reductions / step_unsynced);
  std::printf("| the rest: below zero when the small all-reduces waited for a rank that per-rank BatchNorm waits "
              "for at the gradient all-reduce instead | %.1f | %.1f %% |\n",
              1e3 * (sync_step_seconds - compute - reductions),
              100 * (sync_step_seconds - compute - reductions) / step_unsynced);
  out["phase2"] = {{"one_rank_two_threads", one},
                   {"two_ranks_sync_batchnorm", synced},
                   {"two_ranks_per_rank_batchnorm", unsynced},
                   {"sync_batchnorm_cost", sync_cost},
                   {"step_seconds_per_rank_batchnorm", step_unsynced},
                   {"sync_batchnorm_step_seconds", sync_step_seconds},
                   {"batch_norm_layers", bn_layers},
                   {"sync_batchnorm_compute_seconds", compute},
                   {"sync_batchnorm_us_per_allreduce", 1e6 * inside}};
  out["phase2"]["two_ranks_gradients_after_backward"] = after_backward;
  out["phase2"]["exposed_gradient_seconds"] = exposed_overlapped;
  out["phase2"]["exposed_gradient_seconds_after_backward"] = exposed_after;

  // The latency those small all-reduces have alone, in a tight loop: the direct exchange over Gloo pairs in sync
  // mode that World::all_reduce_sum uses for them (ProcessGroupGloo's ring took 300-400 us each here).
  std::printf("all-reduce of SyncBatchNorm's 2C floats in a tight loop (direct exchange over Gloo pairs in sync "
              "mode), 2 ranks on 127.0.0.1 (median of %d)\n",
              b.small_repeats);
  std::printf("| channels C | us |\n|---:|---:|\n");
  for (const int64_t channels : kSmallChannels) {
    const double seconds = allreduce_seconds(2 * channels, b.small_repeats);
    std::printf("| %lld | %.0f |\n", static_cast<long long>(channels), 1e6 * seconds);
    out["small_allreduce_us"][std::to_string(channels)] = 1e6 * seconds;
  }

  // Seconds of one SGD step on a slice of the minibatch, relative to the whole minibatch (1 rank x 2 threads).
  const double whole_step = median(step_seconds["1 rank x 2 threads"]);
  std::map<int, double> slice_ratio = {{1, 1.0}};
  std::printf("| views per rank and step | ms per step | ratio to %d |\n|---:|---:|---:|\n", b.train_batch);
  std::printf("| %d | %.1f | 1.00 |\n", b.train_batch, whole_step * 1e3);
  for (int slice : slices) {
    if (slice < 2) continue;
    const double s = median(step_seconds["slice " + std::to_string(slice)]);
    slice_ratio[b.train_batch / slice] = s / whole_step;
    std::printf("| %d | %.1f | %.2f |\n", slice, s * 1e3, s / whole_step);
    out["phase2"]["slice_step_ratio"][std::to_string(slice)] = s / whole_step;
  }

  std::map<std::string, MeasuredLink> links;
  if (b.hosts == "netns") {
    const nlohmann::json loopback = {
        {"gradient_floats", out["allreduce"][b.arch]["floats"]},
        {"gradient_seconds", out["allreduce"][b.arch]["seconds"]},
        {"small_seconds", {{"32", 1e-6 * out["small_allreduce_us"]["32"].get<double>()}}},
        {"step_seconds", median(step_seconds["2 ranks x 1 thread, SyncBatchNorm"])}};
    links = bench_links(b, loopback, bn_layers, out);
  }

  if (!b.projection.empty()) {
    const nlohmann::json p = io::read_json_file(b.projection);
    std::map<std::string, double> stages;
    std::vector<std::size_t> stored;
    int epochs_all = 0;
    try {
      stages = p.at("projected_seconds").get<std::map<std::string, double>>();
      stored = p.at("stored").get<std::vector<std::size_t>>();
      epochs_all = p.at("epochs_all").get<int>();
    } catch (const std::exception& e) {
      throw std::runtime_error(b.projection.string() + ": not the JSON of `ile bench project-core50 --out` (" +
                               e.what() + ")");
    }
    double sgd_steps = 0;
    for (std::size_t n : stored) sgd_steps += epochs_all * std::ceil(static_cast<double>(n) / b.train_batch);
    const double bytes = 4.0 * static_cast<double>(parameter_count(b.arch, b.classes));
    const double bn_count = static_cast<double>(bn_layers);
    // SyncBatchNorm's bytes per step and rank: 2C + 1 doubles forward, 2C floats backward, for every layer.
    const double channels = static_cast<double>(bn_channels);
    const double sync_bytes = 8.0 * (2.0 * channels + bn_count) + 4.0 * 2.0 * channels;
    // Each link's latency and bandwidth: measured across the shaped link with --hosts netns, else the model's.
    const auto link_of = [&](const std::string& rate) {
      if (links.count(rate)) return links.at(rate);
      return MeasuredLink{b.latency_us * 1e-6, rate_bits_per_second(rate) / 8};
    };
    std::printf("projection of %s (%s, %.0f SGD steps of %d views; 1 machine: %.2f h)\n", b.projection.string().c_str(),
                p.value("scenario", "?").c_str(), sgd_steps, b.train_batch,
                [&] { double t = 0; for (const auto& [k, v] : stages) t += v; return t / 3600; }());
    std::printf("model: N machines x 2 cores, 1 rank x 2 threads each; describe, phase-1 features, re-embedding "
                "and test description split N ways; phase 2 per step = the measured step on a 1/N slice + a ring "
                "all-reduce of the %.0f MB of gradients (2 (N-1)/N x bytes / bandwidth + 2 (N-1) x latency) + "
                "with SyncBatchNorm its %.0f small all-reduces each way, direct exchanges (latency each + (N-1) x "
                "their %.0f KB per step / bandwidth); the rest as on 1 machine; latency and bandwidth: %s\n",
                bytes / 1e6, bn_count, sync_bytes / 1e3,
                links.empty() ? ("the nominal rate and " + std::to_string(static_cast<int>(b.latency_us)) +
                                 " us per message").c_str()
                              : "measured across the shaped links above");
    for (const std::string rate : {"1gbit", "10gbit"}) {
      const MeasuredLink link = link_of(rate);
      std::printf("%s link: %.0f us per message, %.2f Gbit/s\n", rate.c_str(), 1e6 * link.latency,
                  8 * link.bytes_per_second / 1e9);
      out["projection"]["links"][rate] = {{"latency_seconds", link.latency},
                                          {"bytes_per_second", link.bytes_per_second},
                                          {"measured", links.count(rate) > 0}};
    }
    std::printf("| machines | 1 Gbit/s h | 10 Gbit/s h | 1 Gbit/s h, SyncBatchNorm | 10 Gbit/s h, SyncBatchNorm |\n"
                "|---:|---:|---:|---:|---:|\n");
    for (int machines : {1, 2, 4, 8}) {
      std::vector<double> hours;
      for (const auto& [rate, synced_norm] : std::vector<std::pair<std::string, bool>>{
               {"1gbit", false}, {"10gbit", false}, {"1gbit", true}, {"10gbit", true}}) {
        const MeasuredLink link = link_of(rate);
        const double n = machines;
        double total = 0;
        for (const auto& [stage, seconds] : stages) {
          const bool split = stage == "describe" || stage == "phase1_features" || stage == "reembed" ||
                             stage == "test_describe";
          if (stage == "phase2") {
            const double ratio = slice_ratio.count(machines) ? slice_ratio[machines] : 1.0 / n;  // unmeasured: ideal
            const double allreduce =
                machines == 1 ? 0.0 : ring_allreduce_seconds(bytes, n, link.bytes_per_second, link.latency);
            const double sync = machines == 1 || !synced_norm
                                    ? 0.0
                                    : 2 * bn_count * link.latency + (n - 1) * sync_bytes / link.bytes_per_second;
            total += seconds * ratio + sgd_steps * (allreduce + sync);
          } else {
            total += split ? seconds / n : seconds;
          }
        }
        hours.push_back(total / 3600);
      }
      std::printf("| %d | %.2f | %.2f | %.2f | %.2f |\n", machines, hours[0], hours[1], hours[2], hours[3]);
      out["projection"][std::to_string(machines)] = {{"hours_1gbit", hours[0]},
                                                     {"hours_10gbit", hours[1]},
                                                     {"hours_1gbit_sync_batchnorm", hours[2]},
                                                     {"hours_10gbit_sync_batchnorm", hours[3]}};
    }
  }
  b.out.write(out, "dist");
}

}  // namespace

void add_dist_benchmark(CLI::App& bench) {
  auto* command = bench.add_subcommand(
      "dist", "data parallelism here: Gloo all-reduce, phase 2 on 1 x 2 against 2 x 1, SyncBatchNorm's cost, and "
              "a projection onto N machines (--projection)");
  auto b = std::make_shared<DistBench>();
  command->add_option("--arch", b->arch, "mobilenet_v2 or resnet50")
      ->check(CLI::IsMember(kBatchNormArchs))
      ->capture_default_str();
  command->add_option("--size", b->size, "network input side in pixels")->check(count_within(32, 1024))->capture_default_str();
  command->add_option("--views", b->views, "views phase 2 trains on")->check(count_within(8, 1e6))->capture_default_str();
  command->add_option("--epochs", b->epochs, "phase-2 epochs per measurement")->check(count_within(1, 1000))->capture_default_str();
  command->add_option("--train-batch", b->train_batch, "views per SGD step")->check(count_within(2, 4096))->capture_default_str();
  command->add_option("--repeats", b->repeats, "rounds of the phase-2 measurements (median reported)")
      ->check(count_within(1, 100))
      ->capture_default_str();
  command->add_option("--allreduce-repeats", b->allreduce_repeats, "timed all-reduces per network (median)")
      ->check(count_within(1, 1000))
      ->capture_default_str();
  command->add_option("--small-repeats", b->small_repeats, "timed all-reduces of SyncBatchNorm's size (median)")
      ->check(count_within(1, 100000))
      ->capture_default_str();
  command->add_option("--compute-repeats", b->compute_repeats,
                      "timed forward and backward passes of SyncBatchNorm's compute against BatchNorm2d (median)")
      ->check(count_within(1, 1000))
      ->capture_default_str();
  command->add_option("--projection", b->projection,
                      "JSON of `ile bench project-core50 --out`: project that run onto 1, 2, 4 and 8 machines");
  command->add_option("--latency-us", b->latency_us, "network latency per message in the projection's model")
      ->check(within(0, 1e6))
      ->capture_default_str();
  command->add_option("--classes", b->classes, "head size of the projected run's network (CORe50: 50)")
      ->check(count_within(1, 1e6))
      ->capture_default_str();
  b->out.add_options(*command);
  command->add_flag("--worker", b->worker, "(internal) one phase-2 measurement on the world of the environment");
  command->add_option("--sync-batchnorm", b->sync_batchnorm, "(with --worker) SyncBatchNorm on several ranks")
      ->capture_default_str();
  command->add_option("--overlap-gradients", b->overlap_gradients,
                      "(with --worker) start the gradient all-reduce during backward")
      ->capture_default_str();
  command->add_flag("--link-figures", b->link_figures,
                    "(with --worker) also time the gradient and small all-reduces on this world");
  command->add_option("--hosts", b->hosts,
                      "loopback: ranks on 127.0.0.1; netns: also across a veth link between two network namespaces "
                      "shaped by tc tbf to each of --rates (needs root; scripts/netns_hosts.sh), which the "
                      "projection then uses")
      ->check(CLI::IsMember({"loopback", "netns"}))
      ->capture_default_str();
  command->add_option("--netns-script", b->netns_script, "with --hosts netns: the script that makes the two hosts")
      ->capture_default_str();
  command->add_option("--rates", b->rates,
                      "with --hosts netns: link rates, as tc writes them (1gbit, 500mbit); the projection's 1 and "
                      "10 Gbit/s columns use 1gbit and 10gbit where measured")
      ->capture_default_str();
  add_threads_option(*command, b->threads);
  command->callback([b] { b->worker ? phase2_worker(*b) : bench_dist(*b); });
}

}  // namespace ile::lab
