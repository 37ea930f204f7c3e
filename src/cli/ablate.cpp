#include "commands.h"
#include "experiment.h"
#include "runtime.h"

#include "ile/io/report.h"
#include "ile/io/results.h"

#include <spdlog/spdlog.h>

#include <memory>

namespace ile::cli {

namespace {

struct AblationOptions {
  ExperimentConfig experiment;
  std::vector<std::string> variants = {"off", "inc", "inc+d", "inc+r", "inc+d+r"};
};

// Each variant's own results go to output.dir/<variant>/, the comparison to output.dir/.
void write_variant(const CLI::App& command, const data::Stream& stream, const VariantRun& run,
                   const std::filesystem::path& dir) {
  nlohmann::json config = effective_config(command);
  config["learner"]["variant"] = run.variant;
  const nlohmann::json context = {
      {"config", config}, {"stream", stream.description}, {"descriptor", run.descriptor}, {"memory", memory_table(run)}};
  io::write_run_outputs(dir, run.record, context, run.variant + " - " + stream.description);
}

void ablate(const CLI::App& command, const AblationOptions& o) {
  const ExperimentConfig& c = o.experiment;
  configure_threads(c.threads);
  std::filesystem::remove(c.output_dir / "ablation.md");
  const data::Stream stream = load_stream(c);
  std::vector<io::ComparedRun> compared;
  for (const std::string& variant : o.variants) {
    const VariantRun run = run_variant(stream, c, variant);
    write_variant(command, stream, run, c.output_dir / variant);
    compared.push_back({variant, run.record, run.network_mb, run.peak_rss_mb});
  }
  io::write_comparison(c.output_dir, "ablation", compared, "ablation: " + stream.description, "accuracy.png",
                       "time.png");
  spdlog::info("wrote {}", (c.output_dir / "ablation.md").string());
}

}  // namespace

void add_ablate_command(CLI::App& app) {
  auto* command =
      app.add_subcommand("ablate", "run the Off / Inc / +d / +r variants on one stream and compare them (thesis 8.4.1)");
  auto o = std::make_shared<AblationOptions>();
  add_experiment_options(*command, o->experiment);
  command->add_option("--variants", o->variants, "comma-separated variants")
      ->delimiter(',')
      ->check(CLI::IsMember(variant_names()))
      ->capture_default_str();
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([command, o] { ablate(*command, *o); });
}

}  // namespace ile::cli
