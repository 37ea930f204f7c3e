#pragma once
#include "ile/experiment/runner.h"
#include "ile/experiment/spec.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

// What `ile run`, `ile ablate`, `ile forgetting`, `ile bench core50` and `ile bench mhri` share: the flags of
// an experiment::ExperimentSpec, and how a command runs a protocol's plan.
namespace ile::cli {

// An experiment as the command line gives it: the spec, and how this invocation runs it.
struct ExperimentOptions {
  experiment::ExperimentSpec spec;
  std::filesystem::path resume;  // a run's output.dir to continue from its newest valid checkpoint
  bool overwrite = false;        // replace an earlier run's files in output.dir instead of refusing
  bool quiet = false;            // --quiet: no progress line
  int max_restarts = 0;          // --max-restarts: run under a supervising `ile launch` of one process
};

// Benchmark commands also accept their data options by short names (--root for --data.root, ...).
enum class DataAliases { none, core50, mhri };

enum class KeySections { experiment, dist };
// The keys of experiment::for_each_key as --section.key flags (and config-file keys), with their help, default
// and rule: those of `sections` (the dist section, or all others), for add_protocol_options and
// add_dist_options call it.
void add_key_options(CLI::App& command, experiment::ExperimentSpec& spec, KeySections sections,
                     DataAliases aliases = DataAliases::none);

// What every protocol command takes, in this order: every key but dist's (with `aliases`), --quiet, --resume
// (--help says it continues `what`, "ablation", and `how`, " from its newest valid checkpoint") and --overwrite,
// --seeds, the --dist.* keys; and --config FILE. The rules between keys (experiment::validate) are checked when
// the command starts, after the config file.
void add_protocol_options(CLI::App& command, ExperimentOptions& options, const std::string& what,
                          const std::string& how, DataAliases aliases = DataAliases::none);

// --resume DIR: the run continues in DIR, so another --output.dir or --overwrite contradicts it (a
// CLI::ValidationError), and DIR must be a folder.
ExperimentOptions resolve_resume(const CLI::App& command, const ExperimentOptions& given);

// A protocol of the experiment stage: the plan of a spec's jobs (experiment::run_plan, ablation_plan, ...).
using PlanOf = std::function<experiment::Plan(const experiment::ExperimentSpec& spec)>;

// Checks --resume against --output.dir and --overwrite, joins the world of the --dist.* flags and runs the plan
// of the resolved spec (experiment::run_jobs) with a progress line on the rank that prints. An earlier
// protocol in output.dir is refused naming the flags that resume or replace it.
void run_protocol(const CLI::App& command, const ExperimentOptions& options, const PlanOf& plan);

}  // namespace ile::cli
