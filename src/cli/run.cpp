#include "commands.h"
#include "distributed.h"
#include "experiment.h"
#include "options.h"

#include <iostream>
#include <memory>

namespace ile::cli {

void add_run_command(CLI::App& app) {
  auto* command = app.add_subcommand("run", "learn a stream batch by batch and evaluate after each batch");
  auto config = std::make_shared<ExperimentOptions>();
  add_protocol_options(*command, *config, "run", " from its newest valid checkpoint");
  command
      ->add_option_function<std::string>(
          "--help-keys",
          [](const std::string&) {
            std::cout << experiment::key_table_markdown();
            throw CLI::Success();
          },
          "print every key with its default, what it accepts and what it changes as a table (the README's) and exit")
      ->check(CLI::IsMember({"markdown"}));
  command->callback([command, config] {
    if (config->spec.data.source == "mhri")
      throw experiment::SpecError("data.source",
                                  "mhri is the leave-one-user-out protocol: run it with `ile bench mhri`");
    run_protocol(*command, *config, experiment::run_plan);
  });
}

}  // namespace ile::cli
