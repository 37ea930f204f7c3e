#pragma once
#include "ile/data/progress.h"
#include "ile/data/stream.h"
#include "ile/eval/evaluator.h"
#include "ile/experiment/cost_model.h"
#include "ile/experiment/pipeline.h"
#include "ile/experiment/spec.h"

#include <nlohmann/json.hpp>

#include <cstddef>
#include <filesystem>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace ile::dist {
class World;
struct WorldConfig;
}

// Running what an ExperimentSpec describes. Every protocol — a run with its repetitions, the ablation, the
// forgetting probes, leave-one-user-out folds — is a Plan of jobs (each a spec and a stream) and a reducer that
// merges the finished jobs into the protocol's report; run_jobs runs any plan on any worlds: repetition folders,
// resume of finished jobs, checkpoints, the job queue in jobs mode and merging on rank 0. The caller adds only
// how progress is shown (a RunDisplay) and the worlds it joined.
namespace ile::experiment {

// What a run is about to do, for a display: its name, each step's work (the cost model), where it starts.
struct RunOutline {
  std::string name;  // the variant
  std::vector<StepWork> steps;
  std::size_t first_step = 0;  // from 0; later when resumed
  int head_epochs = 0, all_epochs = 0;
};

// The progress callbacks of each phase of a run.
struct PhaseProgress {
  data::Progress describe, features, head, finetune, reembed, test;
};

// How a run shows the progress of its phases: the command line's progress line with ETAs, or nothing.
class RunDisplay {
 public:
  virtual ~RunDisplay() = default;
  // Before the first step of a run: the callbacks its phases report to, until the next begin().
  virtual PhaseProgress begin(const RunOutline& outline) = 0;
  // After a step's last phase, before the step is logged.
  virtual void step_done() = 0;
};

// Shows nothing: for tests, library callers, and ranks that do not print.
class NoDisplay : public RunDisplay {
 public:
  PhaseProgress begin(const RunOutline&) override { return {}; }
  void step_done() override {}
};

// The ranks a protocol runs on. In data mode every job runs on all ranks of `data` together (sharded describing,
// all-reduced gradients) and `jobs` is a world of one; in jobs mode each rank of `jobs` takes whole jobs from a
// queue and `data` is a world of one. Rank 0 of `data` writes a job's files, rank 0 of both merges.
struct Worlds {
  dist::World& data;
  dist::World& jobs;
  bool writes() const;
  bool merges() const;
};
// Both worlds of one: one process runs every job.
Worlds alone();

// The worlds a process joined, owned while the protocol runs.
struct JoinedWorlds {
  std::unique_ptr<dist::World> data, jobs;
  Worlds worlds() const { return {*data, *jobs}; }
};

// Checks `spec` (validate), then joins `world` (spec.dist.world as torchrun's environment and the command line
// resolve it) in spec.dist.mode, and compares every rank's spec with rank 0's (config_differences between
// ranks): a rank that would compute something else, or share the work otherwise, is refused on every rank,
// naming the rank and the differing keys. A world of one joins nothing.
JoinedWorlds join_world(const ExperimentSpec& spec, const dist::WorldConfig& world);

// One job of a plan: learns spec.variant on its stream into spec.output_dir.
struct Job {
  std::string name;    // in logs and the job queue: "inc+d seed 3"
  ExperimentSpec spec;
  std::string stream;  // names the stream: jobs in a row with the same name load it once
  std::function<data::Stream()> load;
  std::string started;  // logged as the job starts loading its stream ("repetition 2/4: ..."), unless empty
};

struct Plan {
  std::string name;  // "runs", "ablation": its job queue's name, and the protocol in messages
  std::filesystem::path dir;  // the protocol's output_dir: rank 0 holds its lock while the plan runs
  std::vector<Job> jobs;
  // Jobs checkpoint every spec.checkpoint_every batches, and a resumed job continues from its newest checkpoint.
  bool checkpoints = false;
  std::vector<std::string> reports;  // the files in `dir` that `reduce` writes
  // On rank 0, once every job finished: each job's results.json document, in job order.
  std::function<void(const std::vector<nlohmann::json>& results)> reduce;
};

struct RunOptions {
  // Continue the protocol in its dir: finished jobs are read back (refused when their config differs in what
  // changes results), interrupted ones continue from their newest valid checkpoint (plans with checkpoints),
  // the others start. A plan of one job resumed must have a checkpoint.
  bool resume = false;
  // Start afresh in a dir that holds an earlier protocol's files, removing them (its reports at once, each
  // job's files as it starts to learn); without resume or overwrite an earlier protocol is refused.
  bool overwrite = false;
  // An elastic restart (TORCHELASTIC_RESTART_COUNT > 0) of the launch `launch_id` (TORCHELASTIC_RUN_ID): where the
  // dir records that launch (rank 0 writes kLaunchFile there), it is resumed, a job without a checkpoint starting
  // afresh; otherwise it is treated as a new start, so a restart never resumes what another launch left.
  bool restarted = false;
  std::string launch_id;
};

// The file in a plan's dir that names the launch which started it (RunOptions::launch_id).
inline constexpr const char* kLaunchFile = ".ile-launch";
// The environment variable naming the file where a rank tells `ile launch` its position ("phase 2 of step 3/5").
inline constexpr const char* kPositionFileVariable = "ILE_LAUNCH_POSITION_FILE";

// What run_jobs refuses when a plan's dir holds an earlier protocol's files and neither resume nor overwrite is
// asked: the command line names its own flags from it.
class EarlierRun : public std::runtime_error {
 public:
  EarlierRun(std::filesystem::path dir, std::string protocol, std::string files);
  const std::filesystem::path& dir() const { return dir_; }
  const std::string& protocol() const { return protocol_; }  // "run", "ablation"
  const std::string& files() const { return files_; }        // "results.json and 3 more"

 private:
  std::filesystem::path dir_;
  std::string protocol_, files_;
};

// Runs every job of `plan` on `worlds` and merges them on rank 0 (plan.reduce). Each job applies its
// spec.threads (the runtime stage's thread policy, `auto` following the load between phases), writes
// results.json, steps.csv and accuracy.png into its folder (on the rank that writes) and logs one line per step.
// Returns the jobs' results.json documents on the rank that merges, else nothing.
std::vector<nlohmann::json> run_jobs(const Plan& plan, const RunOptions& options, Worlds worlds, RunDisplay& display);

// The protocols, each a plan of `spec`'s jobs:
// a run of spec.variant with its repetitions (seeds, data.run): one in output_dir itself, several each in its
// repetition_folder, compared in output_dir/seeds.md (runs.md for several data runs), .csv and .png; checkpoints.
Plan run_plan(const ExperimentSpec& spec);
// Thesis 8.4.1: each of `variants` on each repetition, into output_dir/<variant>/ (with repetitions, below it in
// repetition_folder), compared in output_dir/ablation.md, .csv, accuracy.png and time.png.
Plan ablation_plan(const ExperimentSpec& spec, const std::vector<std::string>& variants);
// Thesis Fig. 8.4: each of forgetting_probes() on each repetition, into output_dir/<probe folder>/, compared in
// output_dir/forgetting.md, .csv and forgetting.png.
Plan forgetting_plan(const ExperimentSpec& spec);
// Thesis Ch. 7's leave-one-user-out: every fold of load_folds (MHRI users, or a manifest's groups) per seed, into
// output_dir/fold-<user>/ (seed-<N>/ below it with several seeds), reported in output_dir/mhri.json, .md, .csv
// and .png: per-fold accuracy per step and mean ± std over the fold runs.
Plan leave_one_out_plan(const ExperimentSpec& spec);

struct VariantRun {
  std::string variant;
  eval::RunRecord record;
  std::string descriptor;  // the descriptor's summary
  double network_mb = 0;   // parameters of a CNN descriptor (thesis Table 8.4), 0 for static ones
  double peak_rss_mb = 0;  // of this variant's run
};

// Learns `stream` as spec.variant through build_pipeline on `world`, logging one line per step. Writes nothing.
VariantRun run_variant(const data::Stream& stream, const ExperimentSpec& spec, RunDisplay& display,
                       dist::World& world);

}  // namespace ile::experiment
