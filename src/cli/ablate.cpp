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

// Each variant's own results go to output.dir/<variant>/ (with --seeds, output.dir/<variant>/seed-S/), the
// comparison to output.dir/.
nlohmann::json write_variant(const CLI::App& command, const ExperimentConfig& c, const data::Stream& stream,
                             const VariantRun& run, const std::filesystem::path& dir) {
  nlohmann::json config = experiment_config(command, c);
  config["learner"]["variant"] = run.variant;
  config["output"]["dir"] = dir.string();
  const nlohmann::json context = {
      {"config", config}, {"stream", stream.description}, {"descriptor", run.descriptor}, {"memory", memory_table(run)}};
  return io::write_run_outputs(dir, run.record, context, run.variant + " - " + stream.description);
}

void ablate(const CLI::App& command, const AblationOptions& o) {
  const ExperimentConfig& c = o.experiment;
  configure_threads(c.threads);
  std::filesystem::remove(c.output_dir / "ablation.md");
  std::vector<io::ComparedRun> compared;
  for (const std::string& variant : o.variants) compared.push_back({variant, {}});
  const std::string description =
      for_each_seed(c, [&](const ExperimentConfig& one, std::size_t i, const data::Stream& stream) {
        for (std::size_t v = 0; v < o.variants.size(); ++v) {
          const VariantRun run = run_variant(stream, one, o.variants[v]);
          const nlohmann::json results =
              write_variant(command, one, stream, run, seed_folder(c.output_dir / o.variants[v], c, i));
          compared[v].seeds.push_back(io::run_summary(results));
        }
      });
  io::write_comparison(c.output_dir, "ablation", compared, "ablation: " + description, "accuracy.png", "time.png");
  spdlog::info("wrote {}", (c.output_dir / "ablation.md").string());
}

}  // namespace

void add_ablate_command(CLI::App& app) {
  auto* command =
      app.add_subcommand("ablate", "run the Off / Inc / +d / +r variants on one stream and compare them (thesis 8.4.1)");
  auto o = std::make_shared<AblationOptions>();
  add_experiment_options(*command, o->experiment);
  add_seeds_option(*command, o->experiment);
  command->add_option("--variants", o->variants, "comma-separated variants")
      ->delimiter(',')
      ->check(CLI::IsMember(variant_names()))
      ->capture_default_str();
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([command, o] { ablate(*command, *o); });
}

}  // namespace ile::cli
