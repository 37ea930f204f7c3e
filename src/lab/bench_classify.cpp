// `ile bench classify`: what a robot pipeline waits for per image with an exported bundle.
#include "ile/lab/commands.h"

#include "bench_support.h"
#include "cli/options.h"

#include "ile/data/stream.h"
#include "ile/io/recognizer.h"

#include <opencv2/core.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

namespace fs = std::filesystem;

struct ClassifyBench {
  fs::path bundle;
  std::vector<std::string> images;
  int repeats = 200;
  int threads = 0;
  BenchJsonOut out;
};

void bench_classify(const ClassifyBench& b) {
  b.out.stage();
  const int threads = runtime::configure_threads(b.threads);
  Recognizer recognizer = Recognizer::open(b.bundle);
  std::vector<cv::Mat> images;
  for (const std::string& path : b.images) images.push_back(data::load_image(path));
  if (images.empty()) {  // a synthetic view when none is given
    cv::Mat image(128, 128, CV_8UC3);
    cv::randu(image, 0, 255);
    images.push_back(image);
  }
  recognizer.classify(images.front());  // warm-up
  std::vector<double> latencies;
  const auto start = std::chrono::steady_clock::now();
  for (int r = 0; r < b.repeats; ++r) {
    const auto one = std::chrono::steady_clock::now();
    recognizer.classify(images[static_cast<std::size_t>(r) % images.size()]);
    latencies.push_back(seconds_since(one) * 1e3);
  }
  const double total = seconds_since(start);
  std::sort(latencies.begin(), latencies.end());
  const auto percentile = [&](double p) {
    return latencies[std::min(latencies.size() - 1, static_cast<std::size_t>(p * latencies.size()))];
  };
  std::printf("bundle %s, %zu labels, %d thread(s), one image per call, %d calls\n", b.bundle.string().c_str(),
              recognizer.labels().size(), threads, b.repeats);
  std::printf("| p50 ms | p99 ms | images/s |\n|---:|---:|---:|\n| %.2f | %.2f | %.1f |\n", percentile(0.5),
              percentile(0.99), b.repeats / total);
  b.out.write({{"bundle", b.bundle.string()}, {"labels", recognizer.labels().size()}, {"threads", threads},
               {"calls", b.repeats}, {"p50_ms", percentile(0.5)}, {"p99_ms", percentile(0.99)},
               {"images_per_second", b.repeats / total}},
              "classify");
}

}  // namespace

void add_classify_benchmark(CLI::App& bench) {
  auto* bench_command = bench.add_subcommand("classify", "per-image latency (p50, p99) and images/s of a bundle");
  auto b = std::make_shared<ClassifyBench>();
  bench_command->add_option("--bundle", b->bundle, "bundle folder from `ile export`")->required();
  bench_command->add_option("images", b->images, "images to classify in turn (default: one random 128 px view)");
  bench_command->add_option("--repeats", b->repeats, "timed calls")->check(count_within(1, 1e9))->capture_default_str();
  add_threads_option(*bench_command, b->threads);
  b->out.add_options(*bench_command);
  bench_command->callback([b] { bench_classify(*b); });
}

}  // namespace ile::lab
