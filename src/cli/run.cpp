#include "commands.h"
#include "runtime.h"

#include "ile/data/fashion_mnist.h"
#include "ile/data/manifest.h"
#include "ile/descriptors/factory.h"
#include "ile/eval/evaluator.h"
#include "ile/io/results.h"
#include "ile/learner/learner.h"

#include <spdlog/spdlog.h>

#include <filesystem>
#include <memory>

namespace ile::cli {

namespace {

struct RunConfig {
  std::string source = "fashion_mnist";
  std::filesystem::path manifest;
  data::FashionMnistConfig fashion;
  descriptors::DescriptorConfig descriptor;
  std::size_t cap = 0;
  std::string policy = "closest";
  std::string metric = "euclidean";
  int k = 5;
  int n_updates = 5;
  float unknown_distance = 0;
  std::uint64_t seed = 0;
  int threads = 0;
  std::filesystem::path output_dir = "runs/default";
};

void add_run_options(CLI::App& run, RunConfig& c) {
  run.add_option("--data.source", c.source, "fashion_mnist or manifest")
      ->check(CLI::IsMember({"fashion_mnist", "manifest"}))
      ->capture_default_str();
  run.add_option("--data.manifest", c.manifest, "manifest CSV (path,label,split,batch[,group]) for data.source = manifest");
  run.add_option("--data.dir", c.fashion.dir, "folder of the Fashion-MNIST IDX .gz files")->capture_default_str();
  run.add_option("--data.classes_per_batch", c.fashion.classes_per_batch, "fashion_mnist: new classes per batch")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  run.add_option("--data.train_per_class", c.fashion.train_per_class, "fashion_mnist: training images per class (0 = all)")
      ->capture_default_str();
  run.add_option("--data.test_per_class", c.fashion.test_per_class, "fashion_mnist: test images per class (0 = all)")
      ->capture_default_str();
  run.add_option("--data.seed", c.fashion.seed, "fashion_mnist: seed of the in-batch shuffle")->capture_default_str();
  run.add_option("--descriptor.kind", c.descriptor.kind, "raw, hc_rgb, hog or bow_orb")
      ->check(CLI::IsMember(descriptors::descriptor_kinds()))
      ->capture_default_str();
  run.add_option("--descriptor.size", c.descriptor.size,
                 "resize side before describing (0 = the kind's default: raw as stored, hog 64, bow_orb 128)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  run.add_option("--descriptor.vocabulary", c.descriptor.vocabulary, "bow_orb: vocabulary from `ile vocab build`");
  run.add_option("--memory.cap", c.cap, "clusters kept per label, S (0 = unlimited)")->capture_default_str();
  run.add_option("--memory.policy", c.policy, "closest, combination or random: how a full label is shrunk")
      ->check(CLI::IsMember(memory::policy_names()))
      ->capture_default_str();
  run.add_option("--memory.metric", c.metric, "euclidean, cosine or bhattacharyya")
      ->check(CLI::IsMember(memory::metric_names()))
      ->capture_default_str();
  run.add_option("--memory.k", c.k, "neighbours voting in k-NN")->check(CLI::PositiveNumber)->capture_default_str();
  run.add_option("--memory.n_updates", c.n_updates, "combination: every n-th full insert removes the worst cluster")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  run.add_option("--memory.unknown_distance", c.unknown_distance,
                 "predict `unknown` when the nearest centroid is farther than this (0 = off)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  run.add_option("--run.seed", c.seed, "seed of the random memory policy")->capture_default_str();
  add_threads_option(run, c.threads, "--run.threads");
  run.add_option("--output.dir", c.output_dir, "folder for results.json, steps.csv and accuracy.png")
      ->capture_default_str();
}

// A config value as JSON: numbers and booleans typed, everything else a string.
nlohmann::json typed(const std::string& text) {
  if (text == "true" || text == "false") return text == "true";
  try {
    std::size_t used = 0;
    const long long integer = std::stoll(text, &used);
    if (used == text.size()) return integer;
    const double real = std::stod(text, &used);
    if (used == text.size()) return real;
  } catch (const std::exception&) {
  }
  return text;
}

// Every --section.key option with its effective value, nested as {"section": {"key": value}}.
nlohmann::json effective_config(const CLI::App& run) {
  nlohmann::json config = nlohmann::json::object();
  for (const CLI::Option* option : run.get_options()) {
    const std::string name = option->get_single_name();
    const auto dot = name.find('.');
    if (dot == std::string::npos) continue;
    const std::string value = option->count() > 0 ? option->as<std::string>() : option->get_default_str();
    config[name.substr(0, dot)][name.substr(dot + 1)] = typed(value);
  }
  return config;
}

data::Stream load_stream(const RunConfig& c) {
  if (c.source == "manifest") {
    if (c.manifest.empty()) throw CLI::ValidationError("--data.manifest", "is required when data.source = manifest");
    return data::manifest_stream(c.manifest);
  }
  return data::fashion_mnist_stream(c.fashion);
}

void run(const CLI::App& command, const RunConfig& c) {
  const int threads = configure_threads(c.threads);
  // A failed run must leave no results.json behind, including one from an earlier run.
  std::filesystem::remove(c.output_dir / "results.json");
  const nlohmann::json config = effective_config(command);
  spdlog::info("ile run: {} thread(s), output in {}", threads, c.output_dir.string());

  const data::Stream stream = load_stream(c);
  spdlog::info("stream: {}", stream.description);
  const std::unique_ptr<descriptors::Descriptor> descriptor = descriptors::make_descriptor(c.descriptor);
  memory::MemoryConfig memory_config;
  memory_config.cap = c.cap;
  memory_config.policy = memory::parse_policy(c.policy);
  memory_config.metric = memory::parse_metric(c.metric);
  memory_config.k = c.k;
  memory_config.n_updates = c.n_updates;
  if (c.unknown_distance > 0) memory_config.unknown_distance = c.unknown_distance;
  memory_config.seed = c.seed;
  learner::Learner learner(*descriptor, memory_config);

  const std::size_t steps = stream.train_batches.size();
  const eval::RunRecord record = eval::run_stream(stream, learner, [&](const eval::StepRecord& s) {
    spdlog::info(
        "step {}/{}: {} samples, {} labels seen, accuracy {:.2f}%, {} clusters, {:.1f} MB stored "
        "(describe {:.2f} s, insert {:.2f} s, test {:.2f} s)",
        s.step, steps, s.seen_samples, s.seen_labels, 100 * s.evaluation.accuracy, s.clusters,
        s.stored_bytes / 1e6, s.train.describe, s.train.insert,
        s.evaluation.describe_seconds + s.evaluation.predict_seconds);
  });
  io::write_run_outputs(c.output_dir, record, config, stream.description);
  spdlog::info("final accuracy {:.2f}% after {} steps in {:.1f} s; wrote {}",
               record.steps.empty() ? 0.0 : 100 * record.steps.back().evaluation.accuracy, steps, record.seconds,
               (c.output_dir / "results.json").string());
}

}  // namespace

void add_run_command(CLI::App& app) {
  auto* command = app.add_subcommand("run", "learn a stream batch by batch and evaluate after each batch");
  auto config = std::make_shared<RunConfig>();
  add_run_options(*command, *config);
  // CLI11 reads config files for the root app only: the root holds --config and routes every key to `run`,
  // which lets the option fall through to it.
  command->fallthrough();
  command->footer("Config: ile run --config FILE.toml [overrides] reads [section] key = value pairs for the\n"
                  "--section.key options above; options given on the command line win. Unknown keys are errors.");
  app.set_config("--config", "", "run: TOML file whose [section] keys set the --section.key options");
  app.config_formatter(std::make_shared<SectionedConfig>(command->get_name()));
  app.allow_config_extras(CLI::config_extras_mode::error);
  command->callback([command, config] { run(*command, *config); });
}

}  // namespace ile::cli
