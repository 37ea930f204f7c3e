// ile::cli::SectionedConfig::from_config, the TOML config reader, as CLI11 calls it: a root app with
// ile::cli::add_config_option, one subcommand with --section.key options like `ile run`'s, parsed as
// `prog run --config FILE`. CLI11 opens FILE and hands its stream to from_config, then applies the keys it
// returns to the subcommand's options. Every problem is to surface as a CLI::Error.
#include "fuzz_common.h"

#include "cli/options.h"

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::filesystem::path file = ile_fuzz::scratch_dir("config") / "config.toml";
  ile_fuzz::write_file(file, data, size);

  CLI::App app{"ile fuzz", "ile"};
  app.require_subcommand(1);
  ile::cli::add_config_option(app);
  CLI::App* run = app.add_subcommand("run", "a subcommand that takes --config");
  run->fallthrough();
  int cap = 20;
  std::string policy = "closest";
  double learning_rate = 0.01;
  std::size_t train_per_class = 0;
  std::vector<int> sizes;
  bool allow_missing = false;
  int threads = 0;
  run->add_option("--memory.cap", cap, "clusters per label")->check(ile::cli::count_within(0, 1000000));
  run->add_option("--memory.policy", policy, "closest or oldest")->check(CLI::IsMember({"closest", "oldest"}));
  run->add_option("--finetune.learning_rate", learning_rate, "step size")->check(ile::cli::within(0, 1, "("));
  run->add_option("--data.train_per_class", train_per_class, "training images per class");
  run->add_option("--data.sizes", sizes, "a list");
  run->add_option("--data.allow_missing", allow_missing, "a boolean option");
  ile::cli::add_threads_option(*run, threads, "--run.threads");

  const std::string config = file.string();
  const char* argv[] = {"ile", "run", "--config", config.c_str()};
  try {
    app.parse(4, argv);
    ile_fuzz::accepted(("cap " + std::to_string(cap) + ", policy " + policy + ", " + std::to_string(sizes.size()) +
                        " sizes").c_str());
  } catch (const CLI::Error& e) {
    ile_fuzz::expected(e);
  } catch (...) {
    ile_fuzz::report_unexpected("SectionedConfig::from_config (through CLI::App::parse)");
  }
  return 0;
}
