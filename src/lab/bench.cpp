#include "ile/lab/commands.h"

#include "bench_commands.h"
#include "bench_support.h"
#include "cli/commands.h"
#include "cli/options.h"

#include "ile/encoders/encoder.h"
#include "ile/encoders/preprocess.h"
#include "ile/memory/cluster_memory.h"
#include "ile/train/finetuner.h"

#include <nlohmann/json.hpp>
#include <torch/torch.h>

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <map>
#include <memory>
#include <random>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

// Best wall time over `repeats` runs after one warm-up, in seconds.
double best_seconds(int repeats, const std::function<void()>& work) {
  work();
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    work();
    best = std::min(best, seconds_since(start));
  }
  return best;
}

memory::Matrix random_unit_rows(Eigen::Index rows, Eigen::Index dim, std::mt19937& random) {
  std::normal_distribution<float> normal;
  memory::Matrix m(rows, dim);
  for (Eigen::Index i = 0; i < m.size(); ++i) m.data()[i] = normal(random);
  m.rowwise().normalize();
  return m;
}

struct KnnBench {
  int queries = 2048;
  int centroids = 6000;
  int dim = 1280;
  int k = 5;
  int repeats = 5;
  std::string metric = "euclidean";
  int threads = 0;
  BenchJsonOut out;
};

void bench_knn(const KnnBench& b) {
  // Queries, centroids and the query x centroid product, as floats.
  const double gigabytes =
      4.0 * (double(b.queries) * b.dim + double(b.centroids) * b.dim + double(b.queries) * b.centroids) / 1e9;
  if (gigabytes > 8)
    throw CLI::ValidationError("bench knn", "--queries, --centroids and --dim need " + std::to_string(gigabytes) +
                                                " GB of floats; at most 8 GB is allowed");
  b.out.stage();
  const int threads = runtime::configure_threads(b.threads);
  std::mt19937 random(0);
  const memory::Matrix queries = random_unit_rows(b.queries, b.dim, random);
  const memory::Matrix centroids = random_unit_rows(b.centroids, b.dim, random);
  memory::MemoryConfig config;
  config.k = b.k;
  config.metric = memory::parse_metric(b.metric);
  memory::ClusterMemory memory(config);
  for (Eigen::Index i = 0; i < centroids.rows(); ++i) memory.insert(centroids.row(i), int(i % 50), i);

  memory::Matrix product(b.queries, b.centroids);
  const double gemm = best_seconds(b.repeats, [&] { product.noalias() = queries * centroids.transpose(); });
  const double knn = best_seconds(b.repeats, [&] { memory.predict(queries); });
  const double flops = 2.0 * b.queries * double(b.centroids) * b.dim;
  std::printf("k-NN %s, %d queries x %d centroids x %d dims, k = %d, %d thread(s)\n", b.metric.c_str(), b.queries,
              b.centroids, b.dim, b.k, threads);
  std::printf("%-10s %10s %10s\n", "", "seconds", "GFLOP/s");
  std::printf("%-10s %10.4f %10.1f\n", "gemm", gemm, flops / gemm / 1e9);
  std::printf("%-10s %10.4f %10.1f\n", "knn", knn, flops / knn / 1e9);
  std::printf("knn / gemm = %.2f\n", knn / gemm);
  b.out.write({{"queries", b.queries}, {"centroids", b.centroids}, {"dim", b.dim}, {"k", b.k}, {"metric", b.metric},
               {"threads", threads}, {"repeats", b.repeats}, {"gemm_seconds", gemm}, {"knn_seconds", knn},
               {"knn_over_gemm", knn / gemm}},
              "knn");
}

struct EncoderBench {
  std::string arch = "mobilenet_v2";
  int size = 128;
  int batch = 32;
  int iterations = 5;
  int rounds = 5;
  bool python = true;
  int threads = 0;
  BenchJsonOut out;
};

// Images per second of `step` over `iterations` calls after one warm-up call.
double images_per_second(int batch, int iterations, const std::function<void()>& step) {
  step();
  const auto start = std::chrono::steady_clock::now();
  for (int i = 0; i < iterations; ++i) step();
  return batch * iterations / seconds_since(start);
}

// torchvision's figures from scripts/bench_encoder.py, run with the same threads and allocator settings.
std::map<std::string, double> python_figures(const EncoderBench& b, int threads) {
  const std::string script = source_dir() + "/scripts/bench_encoder.py";
  const std::string command = runtime::malloc_environment() + " " + python_binary() + " " + script + " --arch " + b.arch +
                              " --size " + std::to_string(b.size) + " --batch " + std::to_string(b.batch) +
                              " --iterations " + std::to_string(b.iterations) + " --threads " +
                              std::to_string(threads);
  const auto [status, output] = run_command(command);
  if (status != 0) {
    spdlog::warn("the PyTorch side failed ({}); run it by hand to see why", command);
    return {};
  }
  const nlohmann::json figures = nlohmann::json::parse(output, nullptr, false);
  if (!figures.is_object()) return {};
  std::map<std::string, double> parsed;
  for (const auto& [name, value] : figures.items()) {
    if (!value.is_number()) {
      spdlog::warn("the PyTorch side ({}) printed {} = {}, not a number: its figures are left out", command, name,
                   value.dump());
      return {};
    }
    parsed[name] = value.get<double>();
  }
  return parsed;
}

std::map<std::string, double> ile_figures(const EncoderBench& b, encoders::EncoderImpl& encoder,
                                          const torch::Tensor& inputs, const torch::Tensor& labels) {
  std::map<std::string, double> figures;
  for (const bool channels_last : {false, true}) {
    const auto layout = channels_last ? at::MemoryFormat::ChannelsLast : at::MemoryFormat::Contiguous;
    const std::string suffix = channels_last ? "_channels_last" : "";
    encoders::set_weight_layout(encoder, layout);
    const torch::Tensor x = inputs.contiguous(layout);
    encoder.eval();
    figures["inference" + suffix] = images_per_second(b.batch, b.iterations, [&] {
      c10::InferenceMode inference;
      encoder.forward(x);
    });
    if (const auto optimized = encoder.optimized_embedding()) {
      figures["inference_optimized" + suffix] = images_per_second(b.batch, b.iterations, [&] {
        c10::InferenceMode inference;
        encoder.head()(optimized(x));
      });
    }
    encoder.train();
    torch::optim::SGD optimizer(encoder.parameters(), torch::optim::SGDOptions(1e-3).momentum(0.9));
    figures["train" + suffix] = images_per_second(b.batch, b.iterations, [&] {
      train::clear_gradients(optimizer);
      torch::nn::functional::cross_entropy(encoder.forward(x), labels).backward();
      optimizer.step();
    });
  }
  return figures;
}

// Per measure, the best and the worst round.
struct Spread {
  double best = 0;
  double worst = 1e300;
};

void add_round(std::map<std::string, Spread>& spreads, const std::map<std::string, double>& figures) {
  for (const auto& [name, value] : figures) {
    Spread& spread = spreads[name];
    spread.best = std::max(spread.best, value);
    spread.worst = std::min(spread.worst, value);
  }
}

double best_of(const std::map<std::string, Spread>& spreads, const std::string& prefix) {
  double best = 0;
  for (const auto& [name, spread] : spreads)
    if (name.rfind(prefix, 0) == 0) best = std::max(best, spread.best);
  return best;
}

// Rounds alternate ILE and PyTorch so that this VM's speed drift, which reaches 2x within minutes, hits both
// sides alike; each side is scored by its best round.
nlohmann::json spreads_json(const std::map<std::string, Spread>& spreads) {
  nlohmann::json json = nlohmann::json::object();
  for (const auto& [name, spread] : spreads) json[name] = {{"best", spread.best}, {"worst", spread.worst}};
  return json;
}

void bench_encoder(const EncoderBench& b) {
  b.out.stage();
  const int threads = runtime::configure_threads(b.threads);
  torch::manual_seed(0);
  const encoders::Encoder encoder = encoders::make_encoder(b.arch);
  const torch::Tensor inputs = torch::rand({b.batch, 3, b.size, b.size});
  const torch::Tensor labels = torch::randint(0, 1000, {b.batch});
  std::map<std::string, Spread> ile;
  std::map<std::string, Spread> pytorch;
  for (int round = 1; round <= b.rounds; ++round) {
    spdlog::info("round {}/{}: ile", round, b.rounds);
    add_round(ile, ile_figures(b, *encoder, inputs, labels));
    if (!b.python) continue;
    spdlog::info("round {}/{}: pytorch", round, b.rounds);
    add_round(pytorch, python_figures(b, threads));
  }
  std::printf("%s at %d px, batch %d, %d thread(s), %d round(s) of %d step(s), %s\n", b.arch.c_str(), b.size,
              b.batch, threads, b.rounds, b.iterations, runtime::allocator_summary().c_str());
  std::printf("%-44s %10s %10s\n", "images/s", "best", "worst");
  for (const auto& [name, spread] : ile)
    std::printf("ile %-40s %10.1f %10.1f\n", name.c_str(), spread.best, spread.worst);
  nlohmann::json result = {{"arch", b.arch}, {"size", b.size}, {"batch", b.batch}, {"threads", threads},
                           {"rounds", b.rounds}, {"iterations", b.iterations}, {"allocator", runtime::allocator_summary()},
                           {"ile", spreads_json(ile)}};
  if (b.python && pytorch.empty()) std::printf("PyTorch figures unavailable\n");
  if (!b.python || pytorch.empty()) return b.out.write(result, "encoder");
  for (const auto& [name, spread] : pytorch)
    std::printf("pytorch %-36s %10.1f %10.1f\n", name.c_str(), spread.best, spread.worst);
  const double best_inference = std::max({pytorch["eager_inference"].best, pytorch["eager_channels_last_inference"].best,
                                          pytorch["torchscript_optimized_inference"].best});
  const double inference = best_of(ile, "inference") / best_inference;
  const double training = ile["train_channels_last"].best / pytorch["eager_channels_last_train"].best;
  std::printf("inference: ile best / pytorch best = %.2f\n", inference);
  std::printf("training: ile channels_last / pytorch eager channels_last = %.2f\n", training);
  result["pytorch"] = spreads_json(pytorch);
  result["ratios"] = {{"inference", inference}, {"training", training}};
  b.out.write(result, "encoder");
}

}  // namespace

void add_bench_command(CLI::App& app) {
  auto* bench = app.add_subcommand("bench", "benchmarks that print figures");
  bench->fallthrough();  // `ile bench core50 --config F`: --config is the top level's
  bench->require_subcommand(1);
  auto* knn = bench->add_subcommand("knn", "k-NN prediction against a plain GEMM of the same shape");
  auto b = std::make_shared<KnnBench>();
  knn->add_option("--queries", b->queries, "query vectors")->check(count_within(1, 1e6))->capture_default_str();
  knn->add_option("--centroids", b->centroids, "centroids in memory")->check(count_within(1, 1e6))->capture_default_str();
  knn->add_option("--dim", b->dim, "dimension")->check(count_within(1, 65536))->capture_default_str();
  knn->add_option("--k", b->k, "neighbours")->check(count_within(1, 1000))->capture_default_str();
  knn->add_option("--repeats", b->repeats, "timed runs (best is reported)")->check(count_within(1, 1e9))->capture_default_str();
  knn->add_option("--metric", b->metric, "euclidean, cosine or bhattacharyya")
      ->check(CLI::IsMember(memory::metric_names()))
      ->capture_default_str();
  add_threads_option(*knn, b->threads);
  b->out.add_options(*knn);
  knn->callback([b] { bench_knn(*b); });

  auto* encoder = bench->add_subcommand("encoder", "CNN inference and training-step images/s, against PyTorch");
  auto e = std::make_shared<EncoderBench>();
  encoder->add_option("--arch", e->arch, "mobilenet_v2, resnet50 or vgg16")
      ->check(CLI::IsMember(encoders::encoder_archs()))
      ->capture_default_str();
  encoder->add_option("--size", e->size, "input side in pixels")->check(CLI::Range(32, 1024))->capture_default_str();
  encoder->add_option("--batch", e->batch, "images per step")->check(count_within(1, 1e9))->capture_default_str();
  encoder->add_option("--iterations", e->iterations, "timed steps per measure and round")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  encoder->add_option("--rounds", e->rounds, "rounds, ILE then PyTorch in each (the best round is reported)")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  encoder->add_option("--python", e->python, "also time torchvision in /usr/bin/python3 (scripts/bench_encoder.py)")
      ->capture_default_str();
  add_threads_option(*encoder, e->threads);
  e->out.add_options(*encoder);
  encoder->callback([e] { bench_encoder(*e); });

  add_classify_benchmark(*bench);
  cli::add_core50_command(*bench);  // the product's protocols, listed among the benchmarks
  cli::add_mhri_command(*bench);
  add_data_benchmark(*bench);
  add_step_benchmarks(*bench);
  add_dist_benchmark(*bench);
  add_contention_benchmark(*bench);
}

}  // namespace ile::lab
