#include "commands.h"
#include "experiment.h"
#include "runtime.h"

#include "ile/io/report.h"
#include "ile/io/results.h"

#include <spdlog/spdlog.h>

#include <memory>

namespace ile::cli {

namespace {

// Thesis Fig. 8.4, each of experiment::forgetting_probes() on each repetition's stream.
void forgetting(const ExperimentOptions& o) {
  const experiment::ExperimentSpec& c = o.spec;
  experiment::validate(c);
  configure_threads(c.threads);
  std::filesystem::remove(c.output_dir / "forgetting.md");
  const std::vector<experiment::ForgettingProbe>& probes = experiment::forgetting_probes();
  std::vector<io::ComparedRun> compared;
  for (const experiment::ForgettingProbe& probe : probes) compared.push_back({probe.name, {}});
  const std::string description =
      for_each_repetition(c, [&](const experiment::ExperimentSpec& repetition, const data::Stream& stream) {
        for (std::size_t p = 0; p < probes.size(); ++p) {
          experiment::ExperimentSpec one = repetition;
          one.variant = probes[p].variant;
          const VariantRun run = run_variant(stream, one, o.quiet);
          compared[p].seeds.push_back(
              io::run_summary(io::results_json(run.record, {{"memory", memory_table(run)}})));
        }
      });
  io::write_comparison(c.output_dir, "forgetting", compared, "catastrophic forgetting: " + description,
                       "forgetting.png", "");
  spdlog::info("wrote {}", (c.output_dir / "forgetting.md").string());
}

}  // namespace

void add_forgetting_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "forgetting", "retrain on the new batch only, on the selection, or on all data, and compare (thesis Fig. 8.4)");
  auto c = std::make_shared<ExperimentOptions>();
  add_experiment_options(*command, *c);
  add_seeds_option(*command, c->spec);
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([c] { forgetting(*c); });
}

}  // namespace ile::cli
