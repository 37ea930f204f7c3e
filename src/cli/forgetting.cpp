#include "commands.h"
#include "experiment.h"
#include "runtime.h"

#include "ile/io/report.h"

#include <spdlog/spdlog.h>

#include <memory>

namespace ile::cli {

namespace {

// Thesis Fig. 8.4: retraining on the new data only forgets; on the selection (inc+d+r) it keeps up with
// retraining on all data (inc+r) at a fraction of the stored bytes.
void forgetting(const ExperimentConfig& c) {
  configure_threads(c.threads);
  std::filesystem::remove(c.output_dir / "forgetting.md");
  const data::Stream stream = load_stream(c);
  std::vector<io::ComparedRun> compared;
  const auto probe = [&](const std::string& name, const std::string& variant, learner::RetrainData data) {
    const VariantRun run = run_variant(stream, c, variant, data);
    compared.push_back({name, run.record, run.network_mb, run.peak_rss_mb});
  };
  probe("new data only", "inc+d+r", learner::RetrainData::batch);
  probe("selection (inc+d+r)", "inc+d+r", learner::RetrainData::stored_views);
  probe("all data (inc+r)", "inc+r", learner::RetrainData::stored_views);
  io::write_comparison(c.output_dir, "forgetting", compared, "catastrophic forgetting: " + stream.description,
                       "forgetting.png", "");
  spdlog::info("wrote {}", (c.output_dir / "forgetting.md").string());
}

}  // namespace

void add_forgetting_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "forgetting", "retrain on the new batch only, on the selection, or on all data, and compare (thesis Fig. 8.4)");
  auto c = std::make_shared<ExperimentConfig>();
  add_experiment_options(*command, *c);
  command->fallthrough();
  command->footer(kConfigFooter);
  command->callback([c] { forgetting(*c); });
}

}  // namespace ile::cli
