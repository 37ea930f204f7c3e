#include "commands.h"
#include "experiment.h"
#include "runtime.h"

#include "ile/io/results.h"

#include <spdlog/spdlog.h>

#include <memory>

namespace ile::cli {

namespace {

void run(const CLI::App& command, const ExperimentConfig& c) {
  const int threads = configure_threads(c.threads);
  // A failed run must leave no results.json behind, including one from an earlier run.
  std::filesystem::remove(c.output_dir / "results.json");
  spdlog::info("ile run: {} thread(s), output in {}", threads, c.output_dir.string());
  const data::Stream stream = load_stream(c);
  const VariantRun run = run_variant(stream, c, c.variant);
  const nlohmann::json context = {{"config", effective_config(command)},
                                  {"stream", stream.description},
                                  {"descriptor", run.descriptor},
                                  {"memory", memory_table(run)}};
  io::write_run_outputs(c.output_dir, run.record, context, c.variant + " - " + stream.description);
  spdlog::info("final accuracy {:.2f}% after {} steps in {:.1f} s; wrote {}",
               run.record.steps.empty() ? 0.0 : 100 * run.record.steps.back().evaluation.accuracy,
               run.record.steps.size(), run.record.seconds, (c.output_dir / "results.json").string());
}

}  // namespace

void add_run_command(CLI::App& app) {
  auto* command = app.add_subcommand("run", "learn a stream batch by batch and evaluate after each batch");
  auto config = std::make_shared<ExperimentConfig>();
  add_experiment_options(*command, *config);
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([command, config] { run(*command, *config); });
}

}  // namespace ile::cli
