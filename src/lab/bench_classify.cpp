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
  std::vector<std::string> loads = {"two-busy-threads"};
  BenchJsonOut out;
};

void bench_classify(const ClassifyBench& b) {
  b.out.stage();
  Recognizer recognizer = Recognizer::open(b.bundle, {b.threads});
  std::vector<cv::Mat> images;
  for (const std::string& path : b.images) images.push_back(data::load_image(path));
  if (images.empty()) {  // a synthetic view when none is given
    cv::Mat image(128, 128, CV_8UC3);
    cv::randu(image, 0, 255);
    images.push_back(image);
  }
  const std::string threads = b.threads == runtime::kAutoThreads ? "auto" : std::to_string(b.threads);
  std::printf("bundle %s, %zu labels, threads %s, one image per call, %d timed calls per load\n",
              b.bundle.string().c_str(), recognizer.labels().size(), threads.c_str(), b.repeats);
  std::printf("| load | threads at end | p50 ms | p99 ms | images/s | p99 / p99 alone |\n|---|---:|---:|---:|---:|---:|\n");
  nlohmann::json out = {{"bundle", b.bundle.string()}, {"labels", recognizer.labels().size()}, {"threads", threads},
                        {"calls", b.repeats}};
  std::vector<std::string> loads = {"alone"};
  loads.insert(loads.end(), b.loads.begin(), b.loads.end());
  double alone_p99 = 0;
  for (const std::string& load : loads) {
    const Competitors competitors(load);
    const Latencies l = classify_latencies(recognizer, images, b.repeats);
    if (load == "alone") alone_p99 = l.p99;
    std::printf("| %s | %d | %.2f | %.2f | %.1f | %.2f |\n", load.c_str(), l.threads_at_end, l.p50, l.p99,
                l.images_per_second, l.p99 / alone_p99);
    out["loads"][load] = {{"p50_ms", l.p50},
                          {"p99_ms", l.p99},
                          {"images_per_second", l.images_per_second},
                          {"threads_at_end", l.threads_at_end},
                          {"p99_ratio_to_alone", l.p99 / alone_p99}};
  }
  b.out.write(out, "classify");
}

}  // namespace

void add_classify_benchmark(CLI::App& bench) {
  auto* bench_command = bench.add_subcommand("classify", "per-image latency (p50, p99) and images/s of a bundle, alone and beside other processes");
  auto b = std::make_shared<ClassifyBench>();
  bench_command->add_option("--bundle", b->bundle, "bundle folder from `ile export`")->required();
  bench_command->add_option("images", b->images, "images to classify in turn (default: one random 128 px view)");
  bench_command->add_option("--repeats", b->repeats, "timed calls")->check(count_within(1, 1e9))->capture_default_str();
  add_inference_threads_option(*bench_command, b->threads);
  bench_command->add_option("--loads", b->loads, std::string("loads measured after alone: ") + kLoadsHelp)
      ->delimiter(',')
      ->check(CLI::IsMember({"busy-thread", "two-busy-threads", "libtorch-job"}))
      ->capture_default_str();
  b->out.add_options(*bench_command);
  bench_command->callback([b] { bench_classify(*b); });
}

}  // namespace ile::lab
