#include "experiment.h"

#include "distributed.h"
#include "launch.h"
#include "progress.h"
#include "options.h"

#include "ile/dist/world.h"
#include "ile/experiment/spec_keys.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <type_traits>

namespace ile::cli {

namespace fs = std::filesystem;

namespace {

// A flag whose text `parse` turns into `field`'s value (a variant, a policy, data.run's list, ...). The parser
// also judges the text, so it takes what configs before the typed spec recorded (dist.mode 0 or 1); `shown` is
// the default and `offered` what --help says it accepts.
template <typename T, typename Parse>
void add_parsed_option(CLI::App& command, const std::string& names, const experiment::Key& key, T& field,
                       Parse parse, const std::string& shown, const std::string& offered) {
  command.add_option_function<std::string>(names, [&field, parse](const std::string& text) { field = parse(text); },
                                           key.help)
      ->check(CLI::Validator(
          [parse](const std::string& text) {
            try {
              parse(text);
              return std::string();
            } catch (const std::invalid_argument& e) {
              return std::string(e.what());
            }
          },
          offered))
      ->default_str(shown);
}

// A named value's flag: --help offers its choices.
template <typename T>
void add_named_option(CLI::App& command, const std::string& names, const experiment::Key& key, T& field) {
  using Named = experiment::NamedValue<T>;
  std::string offered;
  for (const std::string& choice : Named::choices()) offered += (offered.empty() ? "{" : ",") + choice;
  add_parsed_option(command, names, key, field, Named::parse, Named::name(field), offered + "}");
}

// `key` as the flag `names` bound to `field`. The key's rule checks the flag's text, so that a bad value is
// refused naming the flag before anything runs, and its range or choices show in --help.
template <typename T>
void add_key_option(CLI::App& command, const std::string& names, const experiment::Key& key, T& field) {
  if constexpr (experiment::NamedValue<T>::named) {
    add_named_option(command, names, key, field);
  } else if constexpr (std::is_same_v<T, std::vector<int>>) {  // data.run
    std::string shown;
    for (const int run : field) shown += (shown.empty() ? "" : ",") + std::to_string(run);
    add_parsed_option(command, names, key, field, experiment::parse_data_runs, shown, "RUNS");
  } else {
    CLI::Option* option = command.add_option(names, field, key.help)->capture_default_str();
    if constexpr (std::is_arithmetic_v<T> && !std::is_same_v<T, bool>)
      option->check(bounded(key.bounds.low, key.bounds.high, key.bounds.open_low, key.bounds.open_high,
                            std::is_integral_v<T>));
    if (!key.choices.empty()) option->check(CLI::IsMember(key.choices));
    if (key.check) option->check(CLI::Validator(key.check, ""));
  }
}

}  // namespace

void add_key_options(CLI::App& command, experiment::ExperimentSpec& spec, KeySections sections, DataAliases aliases) {
  experiment::for_each_key(spec, [&](const experiment::Key& key, auto& field) {
    if ((std::string(key.section) == "dist") != (sections == KeySections::dist)) return;
    std::string names = "--" + key.path();
    const std::string name = key.name;
    if (std::string(key.section) == "data" &&
        ((aliases != DataAliases::none && name == "root") ||
         (aliases == DataAliases::core50 && (name == "filelists" || name == "scenario" || name == "run"))))
      names += ",--" + name;
    if constexpr (std::is_same_v<std::decay_t<decltype(field)>, int>) {
      if (&field == &spec.threads) {  // "auto" too, with the help of every command's --threads
        add_threads_option(command, field, names);
        return;
      }
    }
    add_key_option(command, names, key, field);
  });
}

namespace {

void add_experiment_options(CLI::App& command, ExperimentOptions& o, DataAliases aliases) {
  add_key_options(command, o.spec, KeySections::experiment, aliases);
  command.add_flag("--quiet", o.quiet,
                   "no progress line (on a terminal one line with views/s and the ETAs of the phase, the step and "
                   "the run; elsewhere a log line every 30 s)");
}

void add_resume_option(CLI::App& command, ExperimentOptions& o, const std::string& what, const std::string& how) {
  command.add_option("--resume", o.resume,
                     "continue the " + what + " whose output.dir is DIR" + how +
                         " (give the same config: a difference that changes results is refused)");
  command
      .add_option("--max-restarts", o.max_restarts,
                  "run under a supervising parent that starts the " + what +
                      " again when it dies (killed, out of memory), up to this many times, resuming output.dir from "
                      "its newest valid checkpoint: `ile launch --nproc 1 --max-restarts N` of this command. Not "
                      "restarted: a failure like the one before it (the same exit at the same step)")
      ->check(count_within(0, 1000))
      ->capture_default_str();
  command.add_flag("--overwrite", o.overwrite,
                   "start afresh in an output.dir that holds an earlier run, removing that run's files "
                   "(results.json, steps.csv, accuracy.png, checkpoints/step-N.h5 and the comparison's; nothing "
                   "else)");
}

void add_seeds_option(CLI::App& command, experiment::ExperimentSpec& spec) {
  command
      .add_option("--seeds", spec.seeds,
                  "runs per variant: the i-th (from 0) moves " + experiment::seed_key_names() +
                      " by i, writes into seed-<run.seed>/ and the reports give the mean and std over the runs")
      ->check(count_within(1, experiment::kMaxRepetitions))
      ->capture_default_str();
}

}  // namespace

void add_protocol_options(CLI::App& command, ExperimentOptions& o, const std::string& what, const std::string& how,
                          DataAliases aliases) {
  add_experiment_options(command, o, aliases);
  add_resume_option(command, o, what, how);
  add_seeds_option(command, o.spec);
  add_dist_options(command, o.spec);
  command.fallthrough();
  command.footer(kConfigFooter);
}

ExperimentOptions resolve_resume(const CLI::App& command, const ExperimentOptions& given) {
  ExperimentOptions o = given;
  if (o.resume.empty()) return o;
  const CLI::Option* output = command.get_option("--output.dir");
  if (output->count() > 0 && fs::weakly_canonical(output->as<fs::path>()) != fs::weakly_canonical(o.resume))
    throw CLI::ValidationError("--resume", "a resumed run writes into its own folder " + o.resume.string() +
                                               ": drop --output.dir " + output->as<std::string>());
  if (o.overwrite) throw CLI::ValidationError("--overwrite", "cannot be combined with --resume");
  if (!fs::is_directory(o.resume))
    throw std::runtime_error("--resume " + o.resume.string() + ": no such folder, so no valid checkpoint to resume");
  o.spec.output_dir = o.resume;
  return o;
}

namespace {

// This process's command line without --max-restarts and its value: what the supervising launcher runs.
std::vector<std::string> command_without_max_restarts() {
  std::ifstream cmdline("/proc/self/cmdline", std::ios::binary);
  std::vector<std::string> words;
  for (std::string word; std::getline(cmdline, word, '\0');) words.push_back(word);
  std::vector<std::string> kept;
  for (std::size_t i = 0; i < words.size(); ++i) {
    if (words[i] == "--max-restarts") {
      ++i;
      continue;
    }
    if (words[i].rfind("--max-restarts=", 0) != 0) kept.push_back(words[i]);
  }
  return kept;
}

// `ile launch --nproc 1 --max-restarts N` of this command, with this process's threads.
[[noreturn]] void supervise(int max_restarts) {
  LaunchOptions launch_options;
  launch_options.max_restarts = max_restarts;
  if (const char* threads = std::getenv("OMP_NUM_THREADS"); threads != nullptr)
    launch_options.threads_per_rank = std::max(0, std::atoi(threads));
  const int status = launch(launch_options, command_without_max_restarts());
  if (status != 0) throw CLI::RuntimeError(status);
  throw CLI::Success();
}

}  // namespace

void run_protocol(const CLI::App& command, const ExperimentOptions& given, const PlanOf& plan_of) {
  // A rank that a launcher started (it sets TORCHELASTIC_RESTART_COUNT) is supervised already.
  if (given.max_restarts > 0 && std::getenv("TORCHELASTIC_RESTART_COUNT") == nullptr) supervise(given.max_restarts);
  const ExperimentOptions o = resolve_resume(command, given);
  const experiment::JoinedWorlds joined = join_world(command, o.spec);
  const experiment::Worlds worlds = joined.worlds();
  ProgressDisplay display(o.quiet || !worlds.writes());
  experiment::RunOptions options;
  options.resume = !o.resume.empty();
  options.overwrite = o.overwrite;
  // torchrun's elastic agent, or `ile launch`, restarting the world: it continues what its launch started.
  options.restarted = dist::from_environment({}).attempt > 0;
  if (const char* launch_id = std::getenv("TORCHELASTIC_RUN_ID"); launch_id != nullptr) options.launch_id = launch_id;
  try {
    experiment::run_jobs(plan_of(o.spec), options, worlds, display);
  } catch (const experiment::EarlierRun& e) {
    throw std::runtime_error("output.dir " + e.dir().string() + " holds an earlier " + e.protocol() + " (" +
                             e.files() + "): give --resume " + e.dir().string() +
                             " to continue it (its finished runs are read back), --overwrite to replace it, or "
                             "another output.dir");
  }
}

}  // namespace ile::cli
