#include "commands.h"
#include "runtime.h"

#include "ile/memory/cluster_memory.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <memory>
#include <random>

namespace ile::cli {

namespace {

// Best wall time over `repeats` runs after one warm-up, in seconds.
double best_seconds(int repeats, const std::function<void()>& work) {
  work();
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    work();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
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
};

void bench_knn(const KnnBench& b) {
  const int threads = configure_threads(b.threads);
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
  std::printf("knn / gemm = %.2f (target <= 1.5)\n", knn / gemm);
}

}  // namespace

void add_bench_command(CLI::App& app) {
  auto* bench = app.add_subcommand("bench", "benchmarks that print figures");
  bench->require_subcommand(1);
  auto* knn = bench->add_subcommand("knn", "k-NN prediction against a plain GEMM of the same shape");
  auto b = std::make_shared<KnnBench>();
  knn->add_option("--queries", b->queries, "query vectors")->check(CLI::PositiveNumber)->capture_default_str();
  knn->add_option("--centroids", b->centroids, "centroids in memory")->check(CLI::PositiveNumber)->capture_default_str();
  knn->add_option("--dim", b->dim, "dimension")->check(CLI::PositiveNumber)->capture_default_str();
  knn->add_option("--k", b->k, "neighbours")->check(CLI::PositiveNumber)->capture_default_str();
  knn->add_option("--repeats", b->repeats, "timed runs (best is reported)")->check(CLI::PositiveNumber)->capture_default_str();
  knn->add_option("--metric", b->metric, "euclidean, cosine or bhattacharyya")
      ->check(CLI::IsMember(memory::metric_names()))
      ->capture_default_str();
  add_threads_option(*knn, b->threads);
  knn->callback([b] { bench_knn(*b); });
}

}  // namespace ile::cli
