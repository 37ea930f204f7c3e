#include "commands.h"
#include "distributed.h"
#include "experiment.h"
#include "options.h"

#include "ile/experiment/runner.h"

#include <memory>

namespace ile::cli {

namespace {

struct AblationOptions {
  ExperimentOptions experiment;
  std::vector<std::string> variants = experiment::ablation_variants();
};

void ablate(const CLI::App& command, const AblationOptions& o) {
  run_protocol(command, o.experiment,
               [&o](const experiment::ExperimentSpec& spec) { return experiment::ablation_plan(spec, o.variants); });
}

}  // namespace

void add_ablate_command(CLI::App& app) {
  auto* command =
      app.add_subcommand("ablate", "run the Off / Inc / +d / +r variants on one stream and compare them (thesis 8.4.1)");
  auto o = std::make_shared<AblationOptions>();
  add_protocol_options(*command, o->experiment, "ablation", ", reading back its finished variants");
  command->add_option("--variants", o->variants, "comma-separated variants")
      ->delimiter(',')
      ->check(CLI::IsMember(experiment::variant_names()))
      ->capture_default_str();
  command->callback([command, o] { ablate(*command, *o); });
}

}  // namespace ile::cli
