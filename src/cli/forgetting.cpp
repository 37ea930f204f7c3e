#include "commands.h"
#include "experiment.h"
#include "progress.h"
#include "runtime.h"

#include "ile/experiment/runner.h"

#include <memory>

namespace ile::cli {

void add_forgetting_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "forgetting", "retrain on the new batch only, on the selection, or on all data, and compare (thesis Fig. 8.4)");
  auto c = std::make_shared<ExperimentOptions>();
  add_experiment_options(*command, *c);
  add_seeds_option(*command, c->spec);
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([c] {
    experiment::validate(c->spec);
    configure_threads(c->spec.threads);
    ProgressDisplay display(c->quiet);
    experiment::run_forgetting(c->spec, display);
  });
}

}  // namespace ile::cli
