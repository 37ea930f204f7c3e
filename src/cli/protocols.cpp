#include "commands.h"
#include "distributed.h"
#include "experiment.h"
#include "options.h"

#include <memory>

namespace ile::cli {

void add_core50_command(CLI::App& bench) {
  auto* core50 = bench.add_subcommand(
      "core50", "a CORe50 run (NI, NC, NIC, NICv2) with any variant; the usual results in output.dir");
  auto core50_config = std::make_shared<ExperimentOptions>();
  core50_config->spec.data.source = "core50";
  core50_config->spec.output_dir = "runs/core50";
  add_protocol_options(*core50, *core50_config, "run", " from its newest valid checkpoint", DataAliases::core50);
  core50->callback([core50, core50_config] { run_protocol(*core50, *core50_config, experiment::run_plan); });
}

void add_mhri_command(CLI::App& bench) {
  auto* mhri = bench.add_subcommand(
      "mhri", "MHRI leave-one-user-out: one fold per user, per-fold accuracy per step, mean ± std over folds");
  auto mhri_config = std::make_shared<ExperimentOptions>();
  mhri_config->spec.data.source = "mhri";
  mhri_config->spec.output_dir = "runs/mhri";
  add_protocol_options(*mhri, *mhri_config, "protocol", ", reading back its finished folds", DataAliases::mhri);
  mhri->callback([mhri, mhri_config] { run_protocol(*mhri, *mhri_config, experiment::leave_one_out_plan); });
}

}  // namespace ile::cli
