#include "commands.h"
#include "distributed.h"
#include "experiment.h"
#include "options.h"

#include <memory>

namespace ile::cli {

namespace {

// A command that runs one protocol of the experiment stage on `source` data, into `output_dir` by default.
void add_protocol_command(CLI::App& parent, const std::string& name, const std::string& help, const std::string& source,
                          const std::string& output_dir, const std::string& what, const std::string& how,
                          DataAliases aliases, const PlanOf& plan_of) {
  auto* command = parent.add_subcommand(name, help);
  auto config = std::make_shared<ExperimentOptions>();
  config->spec.data.source = source;
  config->spec.output_dir = output_dir;
  add_protocol_options(*command, *config, what, how, aliases);
  command->callback([command, config, plan_of] { run_protocol(*command, *config, plan_of); });
}

}  // namespace

void add_core50_command(CLI::App& bench) {
  add_protocol_command(bench, "core50",
                       "a CORe50 run (NI, NC, NIC, NICv2) with any variant; the usual results in output.dir", "core50",
                       "runs/core50", "run", " from its newest valid checkpoint", DataAliases::core50,
                       experiment::run_plan);
}

void add_mhri_command(CLI::App& bench) {
  add_protocol_command(bench, "mhri",
                       "MHRI leave-one-user-out: one fold per user, per-fold accuracy per step, mean ± std over folds",
                       "mhri", "runs/mhri", "protocol", ", reading back its finished folds", DataAliases::mhri,
                       experiment::leave_one_out_plan);
}

}  // namespace ile::cli
