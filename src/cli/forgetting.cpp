#include "commands.h"
#include "experiment.h"
#include "runtime.h"

#include "ile/io/report.h"
#include "ile/io/results.h"

#include <spdlog/spdlog.h>

#include <memory>

namespace ile::cli {

namespace {

// Thesis Fig. 8.4: retraining on the new data only forgets; on the selection (inc+d+r) it keeps up with
// retraining on all data (inc+r) at a fraction of the stored bytes.
void forgetting(const ExperimentOptions& o) {
  const experiment::ExperimentSpec& c = o.spec;
  experiment::validate(c);
  configure_threads(c.threads);
  std::filesystem::remove(c.output_dir / "forgetting.md");
  struct Probe {
    std::string name;
    experiment::Variant variant;
  };
  const auto retraining_on = [](const std::string& name, learner::RetrainData data) {
    experiment::Variant variant = experiment::Variant::parse(name);
    variant.retrains_on = data;
    return variant;
  };
  const std::vector<Probe> probes = {{"new data only", retraining_on("inc+d+r", learner::RetrainData::batch)},
                                     {"selection (inc+d+r)", experiment::Variant::parse("inc+d+r")},
                                     {"all data (inc+r)", experiment::Variant::parse("inc+r")}};
  std::vector<io::ComparedRun> compared;
  for (const Probe& probe : probes) compared.push_back({probe.name, {}});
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
