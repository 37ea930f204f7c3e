// `ile bench step`: one full incremental update (thesis Ch. 8 inc+d+r) timed stage by stage, optionally against
// the same update in PyTorch eager (scripts/reference_step.py), and `ile bench project-core50`: those per-view
// costs applied to the memory trajectory of an official CORe50 run, to project the whole run's hours.
#include "bench_commands.h"
#include "bench_support.h"
#include "cli/options.h"

#include "ile/data/core50.h"
#include "ile/data/stream.h"
#include "ile/data/temp_dir.h"
#include "ile/descriptors/encoder_descriptor.h"
#include "ile/encoders/encoder.h"
#include "ile/eval/evaluator.h"
#include "ile/experiment/cost_model.h"
#include "ile/experiment/spec.h"
#include "ile/io/atomic_file.h"
#include "ile/learner/learner.h"
#include "ile/train/finetuner.h"

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <memory>
#include <random>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------------------------
// bench step

struct StepBench {
  std::string arch = "mobilenet_v2";
  int size = 128;        // network input side
  int image_size = 128;  // side of the generated views (CORe50: 128)
  std::size_t views = 1200;       // stored views the update trains on (after the new batch is inserted)
  std::size_t batch_views = 300;  // views of the new batch (one new label)
  std::size_t cap = 120;          // S
  int epochs_all = 25;
  int epochs_head = 5;
  int train_batch = 32;
  int encoder_batch = 64;
  std::size_t test = 2249;
  bool channels_last = true;
  bool optimize_inference = false;
  bool in_memory = false;  // batch and test views already decoded (no PNG decode in describe / test)
  bool compare = false;
  int repeats = 1;
  std::uint64_t seed = 0;
  int threads = 0;
  BenchJsonOut out;  // JSON with the measurement and per-view costs
  fs::path keep;  // keep the generated data here instead of a temporary folder
};

// The stages of one update, in order, with what each one counts.
struct Stage {
  const char* key;
  const char* name;
};

const std::vector<Stage>& stages() {
  static const std::vector<Stage> all = {
      {"describe", "describe the new batch (decode + embed)"},
      {"insert", "insert into the memory (merges)"},
      {"preprocess", "stored views to one input tensor"},
      {"phase1_features", "phase 1: frozen backbone features, once"},
      {"phase1_head", "phase 1: head epochs on cached features"},
      {"phase2", "phase 2: all layers"},
      {"update_other", "update: head resize, optimizers, rest"},
      {"reembed", "re-embed the stored views"},
      {"test_describe", "evaluation: describe the test views"},
      {"test_predict", "evaluation: k-NN of the test views"},
  };
  return all;
}

using Seconds = std::map<std::string, double>;

double total_of(const Seconds& s) {
  double total = 0;
  for (const Stage& stage : stages())
    if (s.count(stage.key)) total += s.at(stage.key);
  return total;
}

// Images each stage processes (0: not an image count).
std::map<std::string, double> stage_images(const StepBench& b) {
  const double n = static_cast<double>(b.views);
  return {{"describe", double(b.batch_views)}, {"insert", double(b.batch_views)}, {"preprocess", n},
          {"phase1_features", n},              {"phase1_head", n * b.epochs_head}, {"phase2", n * b.epochs_all},
          {"update_other", 0},                 {"reembed", n},                    {"test_describe", double(b.test)},
          {"test_predict", double(b.test)}};
}

// A procedural CORe50-like view: a background (per view), an object of its label's colour and shape, noise.
// The synthetic workload: a memory of stored views (labels 0..L-1, at most S each, decoded, as a memory holds
// them), a new batch of one new label and a test set over all labels (PNG files unless in_memory).
struct Workload {
  data::Batch fill;   // inserted before the timed step (not timed)
  data::Batch batch;  // the timed step's batch
  data::Batch test;
  fs::path dir;       // where the PNGs and the Python side's inputs are
};

Workload make_workload(const StepBench& b, const fs::path& dir) {
  Workload w;
  w.dir = dir;
  fs::create_directories(dir / "batch");
  fs::create_directories(dir / "test");
  const std::size_t kept_from_batch = b.cap == 0 ? b.batch_views : std::min(b.batch_views, b.cap);
  if (b.views <= kept_from_batch)
    throw CLI::ValidationError("--views", "must exceed the views the memory keeps of the new batch (" +
                                              std::to_string(kept_from_batch) + ")");
  const std::size_t per_label = b.cap == 0 ? 120 : b.cap;
  const std::size_t prefill = b.views - kept_from_batch;
  int label = 0;
  std::ofstream stored(dir / "stored.u8", std::ios::binary);
  nlohmann::json stored_labels = nlohmann::json::array();
  for (std::size_t done = 0; done < prefill; ++label) {
    const std::size_t count = std::min(per_label, prefill - done);
    for (std::size_t i = 0; i < count; ++i, ++done) {
      data::Sample sample;
      sample.image = synthetic_view(label, i, b.image_size, b.seed);
      sample.label = label;
      sample.origin = "stored view " + std::to_string(done);
      stored.write(reinterpret_cast<const char*>(sample.image.data), std::streamsize(sample.image.total() * 3));
      stored_labels.push_back(label);
      w.fill.push_back(std::move(sample));
    }
  }
  stored.close();
  const int new_label = label;
  auto add = [&](data::Batch& batch, const std::string& folder, int view_label, std::size_t index,
                 nlohmann::json& list) {
    data::Sample sample;
    sample.label = view_label;
    const cv::Mat image = synthetic_view(view_label, 100000 + index, b.image_size, b.seed);
    const fs::path file = dir / folder / (std::to_string(index) + ".png");
    if (!cv::imwrite(file.string(), image)) throw std::runtime_error("cannot write " + file.string());
    sample.path = file.string();
    sample.origin = file.string();
    if (b.in_memory) sample.image = data::load_image(sample);
    list.push_back({{"path", file.string()}, {"label", view_label}});
    batch.push_back(std::move(sample));
  };
  nlohmann::json batch_list = nlohmann::json::array(), test_list = nlohmann::json::array();
  for (std::size_t i = 0; i < b.batch_views; ++i) add(w.batch, "batch", new_label, i, batch_list);
  for (std::size_t i = 0; i < b.test; ++i)
    add(w.test, "test", static_cast<int>(i % static_cast<std::size_t>(new_label + 1)), 200000 + i, test_list);

  const nlohmann::json spec = {
      {"arch", b.arch},           {"size", b.size},
      {"image_size", b.image_size}, {"stored_file", (dir / "stored.u8").string()},
      {"stored_labels", stored_labels}, {"batch", batch_list},
      {"test", test_list},        {"cap", b.cap},
      {"k", 5},                   {"epochs_all", b.epochs_all},
      {"epochs_head", b.epochs_head}, {"train_batch", b.train_batch},
      {"encoder_batch", b.encoder_batch}, {"head_lr", 1e-3},
      {"all_lr", 1e-4},           {"momentum", 0.9},
      {"seed", b.seed},           {"in_memory", b.in_memory}};
  std::ofstream(dir / "spec.json") << spec.dump() << "\n";
  return w;
}

// The finetuner, switched off while the memory is filled (that fill is set-up, not the measurement).
class SwitchableUpdater : public train::EncoderUpdater {
 public:
  explicit SwitchableUpdater(train::TwoPhaseFinetuner& finetuner) : finetuner_(finetuner) {}
  bool update(const std::vector<cv::Mat>& views, const std::vector<int>& labels) override {
    return enabled && finetuner_.update(views, labels);
  }
  bool enabled = false;

 private:
  train::TwoPhaseFinetuner& finetuner_;
};

Seconds ile_step(const StepBench& b, const Workload& w) {
  descriptors::EncoderConfig encoder_config;
  encoder_config.input_size = b.size;
  encoder_config.channels_last = b.channels_last;
  encoder_config.optimize_inference = b.optimize_inference;
  encoder_config.batch_size = b.encoder_batch;
  encoder_config.seed = b.seed;
  descriptors::EncoderDescriptor descriptor(b.arch, encoder_config);
  train::FinetuneConfig finetune;
  finetune.head_epochs = b.epochs_head;
  finetune.all_epochs = b.epochs_all;
  finetune.batch_size = b.train_batch;
  finetune.seed = b.seed;
  train::TwoPhaseFinetuner finetuner(descriptor, finetune);
  SwitchableUpdater updater(finetuner);
  memory::MemoryConfig memory_config;
  memory_config.cap = b.cap;
  memory_config.seed = b.seed;
  learner::Learner learner(descriptor, memory_config, &updater);

  auto start = std::chrono::steady_clock::now();
  learner.learn(w.fill);
  spdlog::info("ile: memory filled with {} views in {:.1f} s (set-up, not timed); timing one update: {} new views, "
               "{} stored, {} + {} epochs, {} test views",
               learner.memory().size(), seconds_since(start), w.batch.size(), b.views, b.epochs_head, b.epochs_all,
               w.test.size());
  updater.enabled = true;
  data::Stream stream;  // the two batches as a stream, for the test's experiences
  stream.train_batches = {w.fill, w.batch};
  stream.test = w.test;
  eval::Evaluator evaluator(w.test, eval::label_experiences(stream));
  const learner::StepTimings t = learner.learn(w.batch);
  if (learner.memory().size() != b.views)
    throw std::logic_error("bench step: the memory holds " + std::to_string(learner.memory().size()) +
                           " views after the batch, not " + std::to_string(b.views));
  const train::FinetuneTimings f = finetuner.last_timings();
  const eval::Evaluation e = evaluator.evaluate(learner, stream.train_batches.size());
  Seconds s = {{"describe", t.describe},
               {"insert", t.insert},
               {"preprocess", f.preprocess},
               {"phase1_features", f.features},
               {"phase1_head", f.head},
               {"phase2", f.all},
               {"update_other", std::max(0.0, t.update - f.preprocess - f.features - f.head - f.all)},
               {"reembed", t.reembed},
               {"test_describe", e.describe_seconds},
               {"test_predict", e.predict_seconds}};
  spdlog::info("ile: update done in {:.1f} s (phase 2 {:.1f} s), accuracy {:.2f}% (synthetic data, means nothing)",
               total_of(s), f.all, 100 * e.accuracy);
  return s;
}

// scripts/reference_step.py on the same workload with the same threads and allocator settings; its JSON.
nlohmann::json python_step(const Workload& w, int threads) {
  const std::string script = source_dir() + "/scripts/reference_step.py";
  const std::string command = runtime::malloc_environment() + " " + python_binary() + " " + script + " --spec " +
                              (w.dir / "spec.json").string() + " --threads " + std::to_string(threads);
  spdlog::info("PyTorch side: {}", command);
  const auto [status, output] = run_command(command);
  const nlohmann::json result = nlohmann::json::parse(output, nullptr, false);
  if (status != 0 || !result.is_object())
    throw std::runtime_error("the PyTorch side (scripts/reference_step.py) failed with status " +
                             std::to_string(status) + "; its output: " + output.substr(0, 2000) +
                             "\nrun it by hand to see why: " + command);
  return result;
}

// Per-view costs of ile's stages, the basis of `bench project-core50`.
nlohmann::json per_view_costs(const StepBench& b, const Seconds& s) {
  const double n = static_cast<double>(b.views);
  return {{"describe_per_view", s.at("describe") / double(b.batch_views)},
          {"insert_per_view", s.at("insert") / double(b.batch_views)},
          {"preprocess_per_stored", s.at("preprocess") / n},
          {"features_per_stored", s.at("phase1_features") / n},
          {"head_per_stored_epoch", b.epochs_head > 0 ? s.at("phase1_head") / (n * b.epochs_head) : 0.0},
          {"phase2_per_stored_epoch", b.epochs_all > 0 ? s.at("phase2") / (n * b.epochs_all) : 0.0},
          {"update_other_per_step", s.at("update_other")},
          {"reembed_per_stored", s.at("reembed") / n},
          {"test_describe_per_view", s.at("test_describe") / double(b.test)},
          {"test_predict_per_view_centroid", s.at("test_predict") / (double(b.test) * n)}};
}

std::string rate(double images, double seconds) {
  if (images <= 0 || seconds <= 0) return "–";
  return fmt::format("{:.1f}", images / seconds);
}

// Per stage, the smallest seconds over the repeats (each repeat is a fresh process state: new encoder, memory).
Seconds best_of(const std::vector<Seconds>& runs) {
  Seconds best;
  for (const Seconds& run : runs)
    for (const auto& [key, value] : run) best[key] = best.count(key) ? std::min(best[key], value) : value;
  return best;
}

Seconds python_stages(const nlohmann::json& p) {
  Seconds s;
  for (const Stage& stage : stages())
    if (p["stages"].contains(stage.key)) s[stage.key] = p["stages"][stage.key].get<double>();
  return s;
}

void print_ratio(const std::string& what, double value, const std::string& detail) {
  std::printf("ratio %-58s %6.2f  (%s)\n", what.c_str(), value, detail.c_str());
}

void bench_step(const StepBench& b) {
  const int threads = runtime::configure_threads(b.threads);
  if (b.cap != 0 && b.batch_views == 0) throw CLI::ValidationError("--batch-views", "must be positive");
  b.out.stage();
  std::optional<TempDir> scratch;
  if (b.keep.empty()) scratch.emplace("ile-bench-step");
  const fs::path dir = scratch ? scratch->path() : b.keep;

  auto start = std::chrono::steady_clock::now();
  const Workload w = make_workload(b, dir);
  spdlog::info("bench step: generated {} stored views, a batch of {} and {} test views ({} px{}) in {:.1f} s, in {}",
               w.fill.size(), w.batch.size(), w.test.size(), b.image_size,
               b.in_memory ? ", decoded in memory" : ", batch and test as PNG files", seconds_since(start),
               dir.string());

  std::vector<Seconds> ile_runs, python_runs;
  std::vector<nlohmann::json> python_json;
  for (int r = 0; r < b.repeats; ++r) {
    spdlog::info("repeat {}/{}: ile", r + 1, b.repeats);
    ile_runs.push_back(ile_step(b, w));
    if (b.compare) {
      spdlog::info("repeat {}/{}: PyTorch (scripts/reference_step.py)", r + 1, b.repeats);
      python_json.push_back(python_step(w, threads));
      python_runs.push_back(python_stages(python_json.back()));
    }
  }
  const Seconds ile = best_of(ile_runs);
  const std::map<std::string, double> images = stage_images(b);

  std::printf("bench step: %s at %d px (views %d px, %s), %zu stored views after a batch of %zu new views (S = %zu), "
              "%d + %d epochs, train batch %d, encoder batch %d, %zu test views, %d thread(s), %s%s%s\n",
              b.arch.c_str(), b.size, b.image_size, b.in_memory ? "in memory" : "batch and test decoded from PNG",
              b.views, b.batch_views, b.cap, b.epochs_head, b.epochs_all, b.train_batch, b.encoder_batch, b.test,
              threads, runtime::allocator_summary().c_str(), b.channels_last ? ", channels_last" : ", contiguous",
              b.optimize_inference ? ", inference graph optimised" : "");
  std::printf("SYNTHETIC views (procedural, seed %llu); seconds are the best per stage over %d repeat(s)\n",
              static_cast<unsigned long long>(b.seed), b.repeats);
  nlohmann::json result = {{"config",
                            {{"arch", b.arch}, {"size", b.size}, {"image_size", b.image_size}, {"views", b.views},
                             {"batch_views", b.batch_views}, {"cap", b.cap}, {"epochs_all", b.epochs_all},
                             {"epochs_head", b.epochs_head}, {"train_batch", b.train_batch},
                             {"encoder_batch", b.encoder_batch}, {"test", b.test}, {"channels_last", b.channels_last},
                             {"optimize_inference", b.optimize_inference}, {"in_memory", b.in_memory},
                             {"threads", threads}, {"repeats", b.repeats}, {"allocator", runtime::allocator_summary()}}},
                           {"ile", ile},
                           {"ile_runs", ile_runs},
                           {"costs", per_view_costs(b, ile)}};

  if (!b.compare) {
    std::printf("| stage | seconds | images | img/s |\n|---|---:|---:|---:|\n");
    for (const Stage& stage : stages())
      std::printf("| %s | %.4g | %.0f | %s |\n", stage.name, ile.at(stage.key), images.at(stage.key),
                  rate(images.at(stage.key), ile.at(stage.key)).c_str());
    std::printf("| **whole update** | **%.3f** | | |\n", total_of(ile));
  } else {
    const Seconds py = best_of(python_runs);
    // The Python side's best inference path: eager, or TorchScript optimize_for_inference including its freeze.
    double py_ts_total = 1e300, py_ts_reembed = 0, py_freeze = 0, py_ts_test = 0;
    for (const nlohmann::json& p : python_json) {
      const double freeze = p["torchscript"]["freeze"].get<double>();
      const double reembed = p["torchscript"]["reembed"].get<double>();
      const double test = p["torchscript"]["test_describe"].get<double>();
      if (freeze + reembed + test < py_ts_total) {
        py_ts_total = freeze + reembed + test;
        py_freeze = freeze;
        py_ts_reembed = reembed;
        py_ts_test = test;
      }
    }
    const double py_eager_inference = py.at("reembed") + py.at("test_describe");
    double py_total = total_of(py);
    const bool torchscript_wins = py_ts_total < py_eager_inference;
    if (torchscript_wins) py_total += py_ts_total - py_eager_inference;
    std::printf("| stage | images | ile s | ile img/s | PyTorch eager s | PyTorch img/s | ile speed-up |\n"
                "|---|---:|---:|---:|---:|---:|---:|\n");
    for (const Stage& stage : stages()) {
      const double i = ile.at(stage.key), p = py.count(stage.key) ? py.at(stage.key) : 0.0;
      std::printf("| %s | %.0f | %.4g | %s | %.4g | %s | %s |\n", stage.name, images.at(stage.key), i,
                  rate(images.at(stage.key), i).c_str(), p, rate(images.at(stage.key), p).c_str(),
                  i > 0 && p > 0 ? fmt::format("{:.2f}", p / i).c_str() : "–");
    }
    std::printf("| re-embed, PyTorch TorchScript optimize_for_inference | %zu | | | %.3f | %s | %.2f |\n", b.views,
                py_ts_reembed, rate(double(b.views), py_ts_reembed).c_str(), py_ts_reembed / ile.at("reembed"));
    std::printf("| test describe, PyTorch TorchScript optimize_for_inference | %zu | | | %.3f | %s | %.2f |\n", b.test,
                py_ts_test, rate(double(b.test), py_ts_test).c_str(), py_ts_test / ile.at("test_describe"));
    std::printf("| TorchScript script + freeze + optimize_for_inference, once per update | | | | %.3f | | |\n",
                py_freeze);
    std::printf("| **whole update** (PyTorch: %s for re-embedding and test) | | **%.3f** | | **%.3f** | | **%.2f** |\n",
                torchscript_wins ? "TorchScript incl. freeze" : "eager", total_of(ile), py_total,
                py_total / total_of(ile));
    const double phase1 = ile.at("phase1_features") + ile.at("phase1_head");
    // Same-run ratios only: the goals they are held against are the README's, not this command's.
    const nlohmann::json ratios = {{"phase2_speed", py.at("phase2") / ile.at("phase2")},
                                   {"reembed_speed_vs_torchscript", py_ts_reembed / ile.at("reembed")},
                                   {"phase1_over_phase2", phase1 / ile.at("phase2")},
                                   {"update_time", total_of(ile) / py_total}};
    std::printf("same-run ratios:\n");
    print_ratio("phase 2 speed: ile img/s / PyTorch eager channels_last", ratios["phase2_speed"],
                fmt::format("{} vs {} img/s", rate(images.at("phase2"), ile.at("phase2")),
                            rate(images.at("phase2"), py.at("phase2"))));
    print_ratio("re-embed speed: ile img/s / TorchScript optimize_for_inference", ratios["reembed_speed_vs_torchscript"],
                fmt::format("{} vs {} img/s, freeze {:.2f} s not counted", rate(double(b.views), ile.at("reembed")),
                            rate(double(b.views), py_ts_reembed), py_freeze));
    print_ratio("phase 1 time / phase 2 time (ile)", ratios["phase1_over_phase2"],
                fmt::format("{:.2f} s vs {:.2f} s", phase1, ile.at("phase2")));
    print_ratio("whole update time: ile / scripts/reference_step.py", ratios["update_time"],
                fmt::format("{:.2f} s vs {:.2f} s", total_of(ile), py_total));
    result["ratios"] = ratios;
    result["pytorch"] = py;
    result["pytorch_runs"] = python_json;
    result["pytorch_total"] = py_total;
  }
  result["ile_total"] = total_of(ile);
  b.out.write(result, "step");
}

// ---------------------------------------------------------------------------------------------------------------
// bench project-core50

struct ProjectBench {
  fs::path filelists;
  std::string scenario = "nicv2_79";
  int run = 0;
  std::size_t cap = 120;
  int epochs_all = 25;
  int epochs_head = 5;
  std::size_t test_subsample = 20;
  bool full_test_at_end = true;
  fs::path costs;    // JSON from `bench step --out`; without it a short measurement is made
  fs::path against;  // results.json of a real run of these lists, to compare per stage
  BenchJsonOut out;
  StepBench measure;  // the short measurement
};

// The cost model's work of each step of the official lists' inc+d+r run: the batch, the views stored after it
// (each label keeps min(views of it seen so far, S); S = 0: unlimited), the test views scored.
std::vector<experiment::StepWork> listed_work(const data::Core50Lists& lists, const ProjectBench& p) {
  std::vector<std::vector<int>> labels;
  for (const data::Core50List& batch : lists.train_batches) {
    std::vector<int>& batch_labels = labels.emplace_back();
    for (const data::Core50Line& line : batch.lines) batch_labels.push_back(line.label);
  }
  return experiment::step_work(labels, lists.test.lines.size(), p.cap, experiment::Retraining::stored_views,
                               {p.test_subsample, p.full_test_at_end}, 0);
}

// One of kCostKeys, which check_costs has checked.
double cost(const nlohmann::json& costs, const char* key) { return costs.at(key).get<double>(); }

// The costs a projection needs, each a non-negative number of seconds.
constexpr const char* kCostKeys[] = {"describe_per_view",      "insert_per_view",         "preprocess_per_stored",
                                     "features_per_stored",    "head_per_stored_epoch",   "phase2_per_stored_epoch",
                                     "update_other_per_step",  "reembed_per_stored",      "test_describe_per_view",
                                     "test_predict_per_view_centroid"};

void check_costs(const nlohmann::json& measurement) {
  if (!measurement.is_object() || !measurement.contains("costs") || !measurement["costs"].is_object())
    throw std::invalid_argument("no \"costs\" object");
  if (measurement.contains("config") && !measurement["config"].is_object())
    throw std::invalid_argument("\"config\" is not an object");
  for (const char* key : kCostKeys) {
    const nlohmann::json& costs = measurement["costs"];
    if (!costs.contains(key)) throw std::invalid_argument(std::string("costs.") + key + " is missing");
    if (!costs[key].is_number() || !(costs[key].get<double>() >= 0))
      throw std::invalid_argument(std::string("costs.") + key + " must be a non-negative number of seconds");
  }
}

void bench_project(ProjectBench p) {
  const int threads = runtime::configure_threads(p.measure.threads);
  p.out.stage();
  nlohmann::json measured_run;
  if (!p.against.empty()) {
    measured_run = io::read_json_file(p.against);
    try {
      experiment::ExperimentSpec run;
      run.train.finetune.all_epochs = p.epochs_all;
      run.train.finetune.head_epochs = p.epochs_head;
      run.memory.cap = p.cap;
      run.data.test_subsample = p.test_subsample;
      run.data.full_test_at_end = p.full_test_at_end;
      experiment::from_json(measured_run.at("config"), run);
      if (run.train.finetune.all_epochs < 0 || run.train.finetune.head_epochs < 0 || run.data.test_subsample < 1)
        throw std::invalid_argument("its epochs are negative or its test subsample is 0");
      p.epochs_all = run.train.finetune.all_epochs;
      p.epochs_head = run.train.finetune.head_epochs;
      p.cap = run.memory.cap;
      p.test_subsample = run.data.test_subsample;
      p.full_test_at_end = run.data.full_test_at_end;
    } catch (const std::exception& e) {
      throw std::runtime_error(p.against.string() + ": not the results.json of an ile run (" + e.what() + ")");
    }
    spdlog::info("projecting with the settings of {}: {} + {} epochs, S = {}, test subsample {}", p.against.string(),
                 p.epochs_head, p.epochs_all, p.cap, p.test_subsample);
  }
  const data::Core50Lists lists = data::read_core50_lists(p.filelists, p.scenario, p.run);
  const std::vector<experiment::StepWork> work = listed_work(lists, p);
  std::vector<std::size_t> stored;
  for (const experiment::StepWork& step : work) stored.push_back(step.stored_views);

  nlohmann::json measurement;
  if (!p.costs.empty()) {
    measurement = io::read_json_file(p.costs);
    try {
      check_costs(measurement);
    } catch (const std::invalid_argument& e) {
      throw std::runtime_error(p.costs.string() + ": not the JSON of `ile bench step` (" + e.what() + ")");
    }
  } else {
    spdlog::info("measuring per-view costs with a short bench step ({} views, {} + {} epochs)", p.measure.views,
                 p.measure.epochs_head, p.measure.epochs_all);
    StepBench m = p.measure;
    m.threads = threads;
    m.compare = false;
    Seconds s;
    {
      const TempDir scratch("ile-project");
      s = ile_step(m, make_workload(m, scratch.path()));
    }
    measurement = {{"config", {{"arch", m.arch}, {"size", m.size}, {"image_size", m.image_size}, {"views", m.views},
                               {"batch_views", m.batch_views}, {"epochs_all", m.epochs_all},
                               {"epochs_head", m.epochs_head}, {"test", m.test}, {"threads", threads},
                               {"allocator", runtime::allocator_summary()}}},
                   {"ile", s},
                   {"costs", per_view_costs(m, s)}};
  }
  const nlohmann::json& c = measurement["costs"];

  const std::size_t subsample = std::max<std::size_t>(1, p.test_subsample);
  const std::size_t full_test = lists.test.lines.size();
  const std::size_t reduced_test = (full_test + subsample - 1) / subsample;
  std::map<std::string, double> projected;
  double train_views = 0, phase2_passes = 0, stored_sum = 0;
  const std::size_t steps = work.size();
  std::vector<double> per_step_total;
  for (const experiment::StepWork& w : work) {
    const double batch = static_cast<double>(w.batch_views);
    const double n = static_cast<double>(w.train_views);
    const double tested = static_cast<double>(w.test_views);
    train_views += batch;
    stored_sum += static_cast<double>(w.stored_views);
    phase2_passes += n * p.epochs_all;
    std::map<std::string, double> step = {
        {"describe", batch * cost(c, "describe_per_view")},
        {"insert", batch * cost(c, "insert_per_view")},
        {"preprocess", n * cost(c, "preprocess_per_stored")},
        {"phase1_features", p.epochs_head > 0 ? n * cost(c, "features_per_stored") : 0.0},
        {"phase1_head", n * p.epochs_head * cost(c, "head_per_stored_epoch")},
        {"phase2", n * p.epochs_all * cost(c, "phase2_per_stored_epoch")},
        {"update_other", cost(c, "update_other_per_step")},
        {"reembed", static_cast<double>(w.reembedded_views) * cost(c, "reembed_per_stored")},
        {"test_describe", tested * cost(c, "test_describe_per_view")},
        {"test_predict", tested * static_cast<double>(w.stored_views) * cost(c, "test_predict_per_view_centroid")},
        // the last step of a subsampled run scores the subsample too; results.json does not record that part
        {"test_reduced_at_end",
         static_cast<double>(w.subsample_views) * (cost(c, "test_describe_per_view") +
                                                   static_cast<double>(w.stored_views) *
                                                       cost(c, "test_predict_per_view_centroid"))}};
    double total = 0;
    for (const auto& [key, value] : step) {
      projected[key] += value;
      total += value;
    }
    per_step_total.push_back(total);
  }
  double total = 0;
  for (const auto& [key, value] : projected) total += value;

  const nlohmann::json mc = measurement.value("config", nlohmann::json::object());
  const auto shown = [&](const char* key) {
    if (!mc.contains(key)) return std::string("?");
    return mc[key].is_string() ? mc[key].get<std::string>() : mc[key].dump();
  };
  std::printf("projection: CORe50 %s run %d (%s), inc+d+r, S = %zu, %d + %d epochs, test every %zu%s\n",
              p.scenario.c_str(), p.run, lists.run_dir.string().c_str(), p.cap, p.epochs_head, p.epochs_all,
              subsample, p.full_test_at_end ? " (all at the last step, and the subsample)" : "");
  std::printf("lists: %zu batches, %.0f training views, %zu test views (%zu in the every-%zuth subset)\n", steps,
              train_views, full_test, reduced_test, subsample);
  std::printf("stored views after batch 1: %zu, after batch %zu: %zu, max %zu; summed over steps %.0f; phase 2 "
              "image passes %.0f\n",
              stored.front(), steps, stored.back(), *std::max_element(stored.begin(), stored.end()), stored_sum,
              phase2_passes);
  std::printf("trajectory:");
  for (std::size_t t = 0; t < steps; ++t) std::printf("%s%zu", t == 0 ? " " : ",", stored[t]);
  std::printf("\n");
  std::printf("measurement (%s): %s at %s px, %s stored views, %s + %s epochs, %s thread(s), %s\n",
              p.costs.empty() ? "made now" : p.costs.string().c_str(), shown("arch").c_str(),
              shown("size").c_str(),
              shown("views").c_str(),
              shown("epochs_head").c_str(),
              shown("epochs_all").c_str(),
              shown("threads").c_str(),
              shown("allocator").c_str());
  std::printf("| per-view cost | ms | img/s |\n|---|---:|---:|\n");
  for (const auto& [key, value] : c.items()) {
    if (std::find(std::begin(kCostKeys), std::end(kCostKeys), key) == std::end(kCostKeys)) continue;
    const double v = value.get<double>();
    const bool per_image = key != "update_other_per_step" && key != "test_predict_per_view_centroid";
    if (key == "test_predict_per_view_centroid")
      std::printf("| %s | %.3g ns | |\n", key.c_str(), v * 1e9);
    else
      std::printf("| %s | %.3f | %s |\n", key.c_str(), v * 1e3, per_image && v > 0 ? fmt::format("{:.1f}", 1 / v).c_str() : "");
  }
  std::printf("| stage | projected s | projected h | share |\n|---|---:|---:|---:|\n");
  const std::vector<std::pair<std::string, std::string>> rows = {
      {"describe", "describe the training batches (decode + embed)"},
      {"insert", "insert into the memory"},
      {"preprocess", "stored views to input tensors"},
      {"phase1_features", "phase 1: features once"},
      {"phase1_head", "phase 1: head epochs"},
      {"phase2", "phase 2: all layers"},
      {"update_other", "update: rest"},
      {"reembed", "re-embed the stored views"},
      {"test_describe", "describe the test views"},
      {"test_predict", "k-NN of the test views"},
      {"test_reduced_at_end", "reduced test set again at the last step"}};
  for (const auto& [key, name] : rows)
    std::printf("| %s | %.0f | %.3f | %.1f%% |\n", name.c_str(), projected[key], projected[key] / 3600,
                100 * projected[key] / total);
  constexpr double kThesisSeconds = 38591;
  std::printf("| **whole run** | **%.0f** | **%.2f** | |\n", total, total / 3600);
  std::printf("thesis (GPU, CORe50 inc+d+r MobileNet): %.0f s = %.2f h; projected / thesis = %.2f\n", kThesisSeconds,
              kThesisSeconds / 3600, total / kThesisSeconds);

  nlohmann::json out = {{"scenario", p.scenario},       {"run", p.run},         {"cap", p.cap},
                        {"epochs_all", p.epochs_all},   {"epochs_head", p.epochs_head},
                        {"test_subsample", subsample},  {"stored", stored},     {"projected_seconds", projected},
                        {"total_seconds", total},       {"per_step_seconds", per_step_total},
                        {"thesis_gpu_seconds", kThesisSeconds},
                        {"measurement", measurement}};

  if (!measured_run.is_null()) {
    std::map<std::string, double> measured;
    for (const nlohmann::json& step : measured_run["steps"])
      for (const auto& [key, value] : step["seconds"].items()) measured[key] += value.get<double>();
    if (measured_run["steps"].size() != steps)
      spdlog::warn("{} has {} steps, the lists {}", p.against.string(), measured_run["steps"].size(), steps);
    const std::map<std::string, double> compare = {
        {"describe", projected["describe"]},
        {"insert", projected["insert"]},
        {"update", projected["preprocess"] + projected["phase1_features"] + projected["phase1_head"] +
                       projected["phase2"] + projected["update_other"]},
        {"reembed", projected["reembed"]},
        {"test_describe", projected["test_describe"]},
        {"test_predict", projected["test_predict"]}};
    std::printf("against %s (what its steps record):\n| stage | projected s | measured s | error |\n"
                "|---|---:|---:|---:|\n",
                p.against.string().c_str());
    double projected_sum = 0, measured_sum = 0;
    nlohmann::json errors;
    for (const auto& [key, value] : compare) {
      const double m = measured.count(key) ? measured[key] : 0.0;
      projected_sum += value;
      measured_sum += m;
      const double error = m > 0 ? (value - m) / m : 0.0;
      errors[key] = {{"projected", value}, {"measured", m}, {"error", error}};
      std::printf("| %s | %.2f | %.2f | %+.1f%% |\n", key.c_str(), value, m, 100 * error);
    }
    const double error = (projected_sum - measured_sum) / measured_sum;
    std::printf("| **all recorded stages** | **%.2f** | **%.2f** | **%+.1f%%** |\n", projected_sum, measured_sum,
                100 * error);
    std::printf("projection error on the whole: %+.1f%%\n", 100 * error);
    out["against"] = {{"file", p.against.string()}, {"stages", errors}, {"error", error}};
  }
  p.out.write(out, "project-core50");
}

void add_step_options(CLI::App& command, StepBench& b, bool measurement_only) {
  command.add_option("--arch", b.arch, "mobilenet_v2, resnet50 or vgg16")
      ->check(CLI::IsMember(encoders::encoder_archs()))
      ->capture_default_str();
  command.add_option("--size", b.size, "network input side in pixels")->check(CLI::Range(32, 1024))->capture_default_str();
  command.add_option("--image-size", b.image_size, "side of the generated views (CORe50: 128)")
      ->check(CLI::Range(8, 1024))
      ->capture_default_str();
  const std::string prefix = measurement_only ? "measurement: " : "";
  command.add_option(measurement_only ? "--measure-views" : "--views", b.views,
                     prefix + "stored views the update trains on (after the new batch is inserted)")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  command.add_option(measurement_only ? "--measure-batch-views" : "--batch-views", b.batch_views,
                     prefix + "views of the new batch (one new label)")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  command.add_option(measurement_only ? "--measure-epochs-all" : "--epochs-all", b.epochs_all, prefix + "phase 2 epochs")
      ->check(count_within(0, 1e9))
      ->capture_default_str();
  command.add_option(measurement_only ? "--measure-epochs-head" : "--epochs-head", b.epochs_head,
                     prefix + "phase 1 epochs")
      ->check(count_within(0, 1e9))
      ->capture_default_str();
  command.add_option(measurement_only ? "--measure-test" : "--test", b.test, prefix + "test views")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  command.add_option("--train-batch", b.train_batch, "views per SGD step (changes results)")
      ->check(CLI::Range(2, 4096))
      ->capture_default_str();
  command.add_option("--encoder-batch", b.encoder_batch, "images per inference forward pass")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  command.add_option("--channels-last", b.channels_last, "channels_last layout")->capture_default_str();
  command.add_option("--optimize-inference", b.optimize_inference,
                     "describe with a graph optimised for inference (not vgg16; rounding differs)")
      ->capture_default_str();
  command.add_option("--in-memory", b.in_memory, "batch and test views decoded up front (no PNG decode timed)")
      ->capture_default_str();
  command.add_option("--seed", b.seed, "seed of the views, the network and the minibatch order")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  add_threads_option(command, b.threads);
}

}  // namespace

void add_step_benchmarks(CLI::App& bench) {
  auto* step = bench.add_subcommand(
      "step", "one full inc+d+r update on a memory of N views, timed per stage (optionally against PyTorch)");
  auto b = std::make_shared<StepBench>();
  add_step_options(*step, *b, false);
  step->add_option("--cap", b->cap, "S, clusters per label (0 = unlimited)")->capture_default_str();
  step->add_option("--compare", b->compare, "also run scripts/reference_step.py (PyTorch eager) and print the ratios")
      ->capture_default_str();
  step->add_option("--repeats", b->repeats, "ile and PyTorch alternately this many times; best per stage reported")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  b->out.add_options(*step);  // the measurement and per-view costs, for bench project-core50
  step->add_option("--keep", b->keep, "write the generated views here and keep them (default: a temporary folder)");
  step->callback([b] { bench_step(*b); });

  auto* project = bench.add_subcommand(
      "project-core50", "project a full CORe50 inc+d+r run's hours from per-view costs and the official lists");
  auto p = std::make_shared<ProjectBench>();
  p->measure.views = 600;
  p->measure.batch_views = 300;
  p->measure.epochs_all = 2;
  p->measure.epochs_head = 1;
  p->measure.test = 500;
  project->add_option("--filelists", p->filelists, "CORe50 batches_filelists folder (or one holding the scenarios)")
      ->required();
  project->add_option("--scenario", p->scenario, "nicv2_79, ... (any CORe50 scenario)")->capture_default_str();
  project->add_option("--run", p->run, "run<N>")->capture_default_str();
  project->add_option("--cap", p->cap, "S, clusters per label")->capture_default_str();
  project->add_option("--epochs-all", p->epochs_all, "phase 2 epochs of the projected run")->capture_default_str();
  project->add_option("--epochs-head", p->epochs_head, "phase 1 epochs of the projected run")->capture_default_str();
  project->add_option("--test-subsample", p->test_subsample, "intermediate steps score every n-th test view")
      ->capture_default_str();
  project->add_option("--full-test-at-end", p->full_test_at_end, "the last step scores the whole test set")
      ->capture_default_str();
  project->add_option("--costs", p->costs, "per-view costs from `ile bench step --out FILE` (else measured now)");
  project->add_option("--against", p->against,
                      "results.json of a real run of these lists: compare per stage (its epochs, S, subsample win)");
  p->out.add_options(*project);
  add_step_options(*project, p->measure, true);
  project->callback([p] { bench_project(*p); });
}

}  // namespace ile::lab
