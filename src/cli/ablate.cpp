#include "commands.h"
#include "distributed.h"
#include "experiment.h"
#include "runtime.h"

#include "ile/dist/jobs.h"
#include "ile/experiment/pipeline.h"
#include "ile/io/report.h"
#include "ile/io/results.h"

#include <spdlog/spdlog.h>

#include <memory>
#include <optional>

namespace ile::cli {

namespace {

struct AblationOptions {
  ExperimentOptions experiment;
  std::vector<std::string> variants = experiment::ablation_variants();
};

// Each variant's own results go to output.dir/<variant>/ (with repetitions, below it in repetition_folder), the
// comparison to output.dir/.
nlohmann::json write_variant(const experiment::ExperimentSpec& one, const data::Stream& stream,
                             const VariantRun& run, const std::filesystem::path& dir) {
  experiment::ExperimentSpec written = one;
  written.output_dir = dir;
  const nlohmann::json config = written;
  const nlohmann::json context = {
      {"config", config}, {"stream", stream.description}, {"descriptor", run.descriptor}, {"memory", memory_table(run)}};
  return io::write_run_outputs(dir, run.record, context, run.variant + " - " + stream.description);
}

// The jobs are (repetition, variant) in the order one process runs them; in jobs mode each rank runs the ones it
// takes and writes their folders, and rank 0 writes the comparison from every job's results.json.
void ablate(const CLI::App& command, const AblationOptions& o) {
  const experiment::ExperimentSpec& c = o.experiment.spec;
  configure_threads(c.threads);
  const std::unique_ptr<dist::World> sharing = join_world(command, c);
  // In data mode only rank 0 writes; in jobs mode the process's world is of one and each rank writes its jobs.
  const bool writes = dist::world().is_root();
  std::vector<experiment::ExperimentSpec> runs = experiment::repetitions(c);
  std::vector<std::string> jobs;
  for (const experiment::ExperimentSpec& run : runs)
    for (const std::string& variant : o.variants)
      jobs.push_back(runs.size() == 1 ? variant : variant + " " + experiment::repetition_name(c, run));
  if (writes && sharing->is_root()) std::filesystem::remove(c.output_dir / "ablation.md");
  dist::JobQueue queue(*sharing, "ablate", jobs);
  std::optional<std::size_t> loaded;  // the repetition whose stream is in `stream`
  std::optional<data::Stream> stream;
  while (const std::optional<std::size_t> job = queue.take()) {
    const std::size_t i = *job / o.variants.size(), v = *job % o.variants.size();
    experiment::ExperimentSpec& one = runs[i];
    if (loaded != i) {
      log_repetition(c, i, runs.size(), one);
      stream = experiment::load_stream(one);
      loaded = i;
    }
    if (sharing->size() > 1) spdlog::info("job {}/{}: {}", *job + 1, jobs.size(), jobs[*job]);
    one.variant = experiment::Variant::parse(o.variants[v]);
    const VariantRun run = run_variant(*stream, one, o.experiment.quiet || !dist::world().is_root());
    const nlohmann::json results =
        writes ? write_variant(one, *stream, run,
                               experiment::repetition_folder(c.output_dir / o.variants[v], c, one))
               : nlohmann::json();
    queue.finish(*job, results.dump());
  }
  if (!writes || !sharing->is_root()) return;
  std::vector<io::ComparedRun> compared;
  for (const std::string& variant : o.variants) compared.push_back({variant, {}});
  const std::vector<std::string> texts = queue.results();
  std::string description;
  for (std::size_t job = 0; job < texts.size(); ++job) {
    const nlohmann::json results = nlohmann::json::parse(texts[job]);
    compared[job % o.variants.size()].seeds.push_back(io::run_summary(results));
    description = results.value("stream", "");
  }
  io::write_comparison(c.output_dir, "ablation", compared, "ablation: " + description, "accuracy.png", "time.png");
  spdlog::info("wrote {}", (c.output_dir / "ablation.md").string());
}

}  // namespace

void add_ablate_command(CLI::App& app) {
  auto* command =
      app.add_subcommand("ablate", "run the Off / Inc / +d / +r variants on one stream and compare them (thesis 8.4.1)");
  auto o = std::make_shared<AblationOptions>();
  add_experiment_options(*command, o->experiment);
  add_seeds_option(*command, o->experiment.spec);
  add_dist_options(*command, o->experiment.spec.dist);
  command->add_option("--variants", o->variants, "comma-separated variants")
      ->delimiter(',')
      ->check(CLI::IsMember(experiment::variant_names()))
      ->capture_default_str();
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([command, o] { ablate(*command, *o); });
}

}  // namespace ile::cli
