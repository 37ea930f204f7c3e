#include "commands.h"
#include "distributed.h"
#include "experiment.h"
#include "options.h"

#include "ile/experiment/runner.h"

#include <memory>

namespace ile::cli {

void add_forgetting_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "forgetting", "retrain on the new batch only, on the selection, or on all data, and compare (thesis Fig. 8.4)");
  auto c = std::make_shared<ExperimentOptions>();
  add_protocol_options(*command, *c, "forgetting probes", ", reading back the finished ones");
  command->callback([command, c] { run_protocol(*command, *c, experiment::forgetting_plan); });
}

}  // namespace ile::cli
