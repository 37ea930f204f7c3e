#include "ile/experiment/runner.h"

#include "ile/data/clock.h"
#include "ile/dist/jobs.h"
#include "ile/dist/world.h"
#include "ile/encoders/cpu_isa.h"
#include "ile/eval/metrics.h"
#include "ile/experiment/spec_keys.h"
#include "ile/io/atomic_file.h"
#include "ile/io/checkpoint.h"
#include "ile/io/report.h"
#include "ile/io/results.h"
#include "ile/io/run_folder.h"
#include "ile/runtime/threads.h"

#include <spdlog/spdlog.h>

#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <exception>
#include <fstream>
#include <functional>
#include <optional>

namespace ile::experiment {

namespace fs = std::filesystem;

bool Worlds::writes() const { return data.is_root(); }
bool Worlds::merges() const { return data.is_root() && jobs.is_root(); }

Worlds alone() { return {dist::alone(), dist::alone()}; }

EarlierRun::EarlierRun(fs::path dir, std::string protocol, std::string files)
    : std::runtime_error("output.dir " + dir.string() + " holds an earlier " + protocol + " (" + files +
                         "): resume it, overwrite it, or choose another output.dir"),
      dir_(std::move(dir)), protocol_(std::move(protocol)), files_(std::move(files)) {}

namespace {

// Linux resets a process's peak RSS when "5" is written to clear_refs, so each variant gets its own peak.
void reset_peak_rss() { std::ofstream("/proc/self/clear_refs") << "5"; }

double peak_rss_mb() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;  // in kB
  return 0;
}

nlohmann::json memory_table(const VariantRun& run) {
  const double stored = run.record.steps.empty() ? 0.0 : run.record.steps.back().stored_bytes / 1e6;
  return {{"stored_mb", stored}, {"network_mb", run.network_mb}, {"peak_rss_mb", run.peak_rss_mb}};
}

nlohmann::json runtime_table(int threads, int ranks) {
  return {{"threads", threads},
          {"threads_follow_load", runtime::threads_follow_load()},
          {"ranks", ranks},
          {"allocator", runtime::allocator_summary()},
          {"openmp_wait", runtime::openmp_wait_summary()},
          {"denormals", runtime::flush_denormals() ? "flushed to zero" : "kept"},
          {"onednn_isa", encoders::onednn_cpu_isa()}};
}

// Where a run writes its checkpoints and, when resuming, the one it continues from.
struct Checkpointing {
  io::CheckpointFolder folder;
  std::size_t every = 1;
  nlohmann::json config;  // the spec, stored in each checkpoint
  std::optional<io::Checkpoint> resume;
};

// Tells `ile launch` where this rank is ("phase 2 of step 3/5"), through the file it names in
// kPositionFileVariable, so that a failure it reports says where the run was; each position replaces the last.
void report_position(const std::string& position) {
  static const int fd = [] {
    const char* file = std::getenv(kPositionFileVariable);
    return file == nullptr ? -1 : ::open(file, O_WRONLY | O_CREAT | O_CLOEXEC, 0600);
  }();
  if (fd < 0) return;
  if (::pwrite(fd, position.data(), position.size(), 0) >= 0) (void)!::ftruncate(fd, static_cast<off_t>(position.size()));
}

// A display's callback that reports the phase's start as the position of `step` (from 0, of `steps`) and lets
// `auto` threads follow the load first: between chunks and minibatches, where changing the thread count is safe.
data::Progress following_load(data::Progress shown, const char* phase, const std::size_t& step, std::size_t steps) {
  return [shown = std::move(shown), phase, &step, steps](std::size_t done, std::size_t total) {
    if (done == 0) report_position(fmt::format("{} of step {}/{}", phase, step + 1, steps));
    runtime::adapt_threads();
    if (shown) shown(done, total);
  };
}

// `ready`, when given, runs once the pipeline is built and its memory estimate passed, before anything is
// learned: what a run replaces is removed only then.
VariantRun learn(const data::Stream& stream, const ExperimentSpec& spec, RunDisplay& display, dist::World& world,
                 Checkpointing* checkpointing, const std::function<void()>& ready = {}) {
  reset_peak_rss();
  const std::string variant = spec.variant.name();
  Pipeline p = build_pipeline(spec, stream, world);
  learner::Learner& learner = *p.learner;
  train::TwoPhaseFinetuner* finetuner = p.updater.get();
  if (p.softmax && checkpointing) {
    if (checkpointing->resume) throw SpecError("resume", "the softmax baseline has no checkpoints");
    spdlog::warn("the softmax baseline writes no checkpoints");
    checkpointing = nullptr;
  }
  eval::RunRecord resumed;
  if (checkpointing && checkpointing->resume) {
    io::restore_checkpoint(*checkpointing->resume, learner, finetuner);
    resumed = checkpointing->resume->record;
  }

  const data::Stream& learned = *p.stream;
  const eval::TestSchedule schedule = test_schedule(spec);
  const MemoryEstimate estimate = estimate_memory(p, spec);
  if (ready) ready();
  spdlog::info("{}: {}, descriptor {}, memory {}", variant, learned.description, p.descriptor->summary(),
               estimate.summary());
  const std::size_t steps = learned.train_batches.size();
  const std::size_t first_step = resumed.steps.size();
  const PhaseProgress shown = display.begin(
      {variant, step_work(p, spec, first_step), first_step, p.finetune.head_epochs, p.finetune.all_epochs});
  std::size_t step = first_step;  // the one being learned, from 0
  learner.set_progress({following_load(shown.describe, "describe", step, steps),
                        following_load(shown.reembed, "re-embed", step, steps)});
  if (finetuner)
    finetuner->set_progress({following_load(shown.features, "phase 1 features", step, steps),
                             following_load(shown.head, "phase 1 head", step, steps),
                             following_load(shown.finetune, "phase 2", step, steps)});
  VariantRun run{variant, {}, p.descriptor->summary(), 0, 0};
  run.record = eval::run_stream(learned, learner, [&](const eval::StepRecord& s, const eval::RunRecord& so_far) {
    display.step_done();
    std::string training = fmt::format("describe {:.2f} s, insert {:.2f} s", s.train.describe, s.train.insert);
    if (finetuner) {
      const train::FinetuneTimings& t = finetuner->last_timings();
      training += fmt::format(", finetune {:.1f} s (features {:.1f}, head {:.1f}, all layers {:.1f}), re-embed {:.1f} s",
                              s.train.update, t.features, t.head, t.all, s.train.reembed);
    }
    const std::string tested =
        s.test_subsample > 1 ? fmt::format(" (every {}th test sample)", s.test_subsample) : std::string();
    spdlog::info("{} step {}/{}: {} samples, {} labels seen, accuracy {:.2f}%{}, {} clusters, {:.1f} MB stored ({}, test {:.2f} s)",
                 variant, s.step, steps, s.seen_samples, s.seen_labels, 100 * s.evaluation.accuracy, tested,
                 s.clusters, s.stored_bytes / 1e6, training,
                 s.evaluation.describe_seconds + s.evaluation.predict_seconds);
    if (s.subsampled)
      spdlog::info("{} step {}/{}: on every {}th test sample {:.2f}%", variant, s.step, steps, schedule.subsample,
                   100 * s.subsampled->accuracy);
    if (checkpointing && checkpointing->every > 0 &&
        (s.step % checkpointing->every == 0 || static_cast<std::size_t>(s.step) == steps)) {
      const auto start = std::chrono::steady_clock::now();
      report_position(fmt::format("the checkpoint of step {}/{}", s.step, steps));
      const fs::path file = checkpointing->folder.save(
          io::capture_checkpoint(learner, finetuner, checkpointing->config, variant, learned.label_names, so_far));
      spdlog::info("checkpoint {} ({:.1f} MB, {:.2f} s)", file.string(), fs::file_size(file) / 1e6,
                   seconds_since(start));
    }
    step = static_cast<std::size_t>(s.step);
  }, schedule, std::move(resumed), following_load(shown.test, "test", step, steps));
  run.network_mb = network_mb(p);
  run.peak_rss_mb = peak_rss_mb();
  return run;
}

std::string differences_list(const std::vector<std::string>& differences) {
  std::string list;
  for (const std::string& difference : differences) list += "\n  " + difference;
  return list;
}

// A job's results.json from an earlier run, refused (naming it) unless it ran what `spec` would run.
nlohmann::json finished_job(const ExperimentSpec& spec) {
  const fs::path file = spec.output_dir / "results.json";
  nlohmann::json results = io::read_json_file(file);
  try {
    io::run_summary(results);
    const std::vector<std::string> differences =
        config_differences(results.at("config"), nlohmann::json(spec), Compared::results);
    if (!differences.empty())
      throw std::runtime_error("it ran another config than this command gives (then -> now):" +
                               differences_list(differences));
  } catch (const std::exception& e) {
    throw std::runtime_error(file.string() + ": " + e.what());
  }
  return results;
}

// How a job of a plan starts, as rank 0 found its folder.
enum class Start { fresh, finished, from_checkpoint };
NLOHMANN_JSON_SERIALIZE_ENUM(Start, {{Start::fresh, "fresh"},
                                     {Start::finished, "finished"},
                                     {Start::from_checkpoint, "from_checkpoint"}})

// "results.json and 3 more"
std::string count_text(const std::vector<fs::path>& files, const fs::path& dir) {
  return files.front().lexically_relative(dir).string() +
         (files.size() > 1 ? " and " + std::to_string(files.size() - 1) + " more" : "");
}

// Whether `o` continues what `plan`'s dir holds: --resume, or an elastic restart of the launch that started it.
bool continues(const Plan& plan, const RunOptions& o) {
  if (o.resume) return true;
  if (!o.restarted || o.launch_id.empty()) return false;
  std::ifstream recorded(plan.dir / kLaunchFile);
  std::string launch;
  return std::getline(recorded, launch) && launch == o.launch_id;
}

// Rank 0's checks of a plan's folders before any job learns, so that a bad state fails before anything is
// written: the earlier protocol there is refused unless resumed or overwritten, a resumed job's results or
// checkpoints are found, a `checkpoints` path is writable. Returns how each job starts.
std::vector<Start> check_folders(const Plan& plan, const RunOptions& o) {
  std::vector<Start> starts(plan.jobs.size(), Start::fresh);
  std::vector<fs::path> earlier;
  for (const std::string& report : plan.reports)
    if (fs::exists(plan.dir / report)) earlier.push_back(plan.dir / report);
  for (std::size_t j = 0; j < plan.jobs.size(); ++j) {
    const ExperimentSpec& spec = plan.jobs[j].spec;
    const fs::path checkpoints = spec.output_dir / "checkpoints";
    if (plan.checkpoints && spec.checkpoint_every > 0 && fs::exists(checkpoints) && !fs::is_directory(checkpoints))
      throw std::runtime_error(checkpoints.string() + ": is not a folder, so no checkpoint can be written there; "
                               "move it away or turn checkpoints off (checkpoint.every = 0)");
    if (o.resume && fs::exists(spec.output_dir / "results.json")) {
      finished_job(spec);  // refused here if it ran something else
      starts[j] = Start::finished;
    } else if (o.resume && plan.checkpoints &&
               !io::CheckpointFolder(checkpoints, spec.checkpoint_keep).all().empty()) {
      starts[j] = Start::from_checkpoint;
    } else if (o.resume && !o.restarted && plan.jobs.size() == 1 && plan.checkpoints) {
      throw std::runtime_error("no valid checkpoint in " + checkpoints.string());
    }
    if (starts[j] == Start::fresh)
      for (const fs::path& file : io::run_files_in(spec.output_dir)) earlier.push_back(file);
  }
  if (!o.resume && !o.overwrite && !earlier.empty())
    throw EarlierRun(plan.dir, plan.jobs.size() == 1 ? "run" : plan.name, count_text(earlier, plan.dir));
  return starts;
}

// Rank 0's verdict (each job's Start, or its refusal) reaches every rank through both worlds (one is a world of
// one), so that all skip the same jobs and a refusal stops them all.
std::vector<Start> agree_on_starts(const Plan& plan, const RunOptions& o, Worlds worlds) {
  std::string verdict;
  std::exception_ptr refusal;  // rethrown as it is on rank 0 (an EarlierRun stays one)
  try {
    if (worlds.merges()) verdict = nlohmann::json(check_folders(plan, o)).dump();
  } catch (const std::exception& e) {
    refusal = std::current_exception();
    verdict = std::string("refused: ") + e.what();
  }
  for (dist::World* world : {&worlds.jobs, &worlds.data})
    verdict = world->all_gather_text(plan.name + "/checked", verdict).front();
  if (refusal) std::rethrow_exception(refusal);
  if (verdict.rfind("refused: ", 0) == 0) throw std::runtime_error("rank 0 " + verdict);
  return nlohmann::json::parse(verdict).get<std::vector<Start>>();
}

// Learns one job and writes its files (on the rank that writes); returns its results.json document there.
nlohmann::json run_job(const Plan& plan, const Job& job, Start start, const data::Stream& stream,
                       const RunOptions& o, Worlds worlds, RunDisplay& display) {
  const ExperimentSpec& spec = job.spec;
  const bool writes = worlds.writes();
  const int threads = runtime::configure_threads(spec.threads);
  spdlog::info("{}{}, output in {}", runtime::threads_summary(threads),
               worlds.data.size() > 1 ? fmt::format(" on each of {} ranks", worlds.data.size()) : "",
               spec.output_dir.string());
  // Rank 0 holds the plan's folder; a job's own folder is held while it learns.
  std::optional<io::RunFolder> folder;
  if (writes && !(worlds.merges() && spec.output_dir == plan.dir)) folder.emplace(spec.output_dir);
  std::optional<Checkpointing> checkpointing;
  if (plan.checkpoints) {
    checkpointing.emplace(Checkpointing{io::CheckpointFolder(spec.output_dir / "checkpoints", spec.checkpoint_keep),
                                        writes ? spec.checkpoint_every : 0, nlohmann::json(spec), std::nullopt});
    if (start == Start::from_checkpoint) {
      auto found = checkpointing->folder.newest_valid([](const fs::path& file, const std::string& why) {
        spdlog::warn("skipping checkpoint {}: {}", file.string(), why);
      });
      if (!found) throw std::runtime_error("no valid checkpoint in " + checkpointing->folder.dir().string());
      const std::vector<std::string> differences =
          config_differences(found->second.config, checkpointing->config, Compared::results);
      if (!differences.empty())
        throw std::runtime_error("refusing to resume from " + found->first.string() +
                                 ": the config differs in what changes results (checkpoint -> now):" +
                                 differences_list(differences));
      spdlog::info("resuming from {} after {} batches", found->first.string(), found->second.record.steps.size());
      checkpointing->resume = std::move(found->second);
    }
  }
  const auto replace_earlier = [&] {
    if (!writes) return;
    // A failed resumed job must leave no results.json behind: the one there may be of an earlier end.
    if (start == Start::from_checkpoint) {
      fs::remove(spec.output_dir / "results.json");
      return;
    }
    const std::vector<fs::path> files = io::run_files_in(spec.output_dir);
    for (const fs::path& file : files) fs::remove(file);
    if (!files.empty())
      spdlog::warn("{}: removed {} file(s) of an earlier run in {}", o.overwrite ? "--overwrite" : "resume",
                   files.size(), spec.output_dir.string());
  };
  const VariantRun run =
      learn(stream, spec, display, worlds.data, checkpointing ? &*checkpointing : nullptr, replace_earlier);
  if (!writes) return {};
  const nlohmann::json context = {{"config", nlohmann::json(spec)},
                                  {"stream", stream.description},
                                  {"descriptor", run.descriptor},
                                  {"memory", memory_table(run)},
                                  {"runtime", runtime_table(threads, worlds.data.size())}};
  nlohmann::json results =
      io::write_run_outputs(spec.output_dir, run.record, context, run.variant + " - " + stream.description);
  const eval::ContinualSummary figures = eval::summarize(eval::accuracy_matrix(run.record));
  const auto percent = [](const std::optional<double>& v) -> std::string {
    return v ? fmt::format("{:.2f}%", 100 * *v) : "–";
  };
  spdlog::info("final accuracy {:.2f}% (average over experiences {}, forgetting {}, BWT {}) after {} steps in "
               "{:.1f} s; wrote {}",
               run.record.steps.empty() ? 0.0 : 100 * run.record.steps.back().evaluation.accuracy,
               percent(figures.average_accuracy), percent(figures.forgetting), percent(figures.bwt),
               run.record.steps.size(), run.record.seconds, (spec.output_dir / "results.json").string());
  return results;
}

}  // namespace

std::vector<nlohmann::json> run_jobs(const Plan& plan, const RunOptions& given, Worlds worlds,
                                     RunDisplay& display) {
  // Rank 0 holds the plan's folder from its checks to its reports, and alone decides what the folder continues.
  std::optional<io::RunFolder> folder;
  RunOptions o = given;
  if (worlds.merges()) {
    folder.emplace(plan.dir);
    o.resume = continues(plan, given);
    if (given.restarted && o.resume && !given.resume)
      spdlog::info("restarted by launch {}: continuing {}", given.launch_id, plan.dir.string());
  }
  const std::vector<Start> starts = agree_on_starts(plan, o, worlds);
  if (worlds.merges() && !o.launch_id.empty()) io::write_file_atomically(plan.dir / kLaunchFile, o.launch_id + "\n");
  if (worlds.merges() && (o.resume || o.overwrite)) {
    std::size_t removed = 0;  // derived from the jobs: it would mix earlier and new ones
    for (const std::string& report : plan.reports) removed += fs::remove(plan.dir / report) ? 1 : 0;
    if (removed > 0)
      spdlog::warn("removed {} report file(s) of the earlier {} in {}; each run's files go as it starts", removed,
                   plan.name, plan.dir.string());
  }

  std::vector<std::string> names;
  for (const Job& job : plan.jobs) names.push_back(job.name);
  dist::JobQueue queue(worlds.jobs, plan.name, names);
  std::optional<std::string> loaded;  // the name of the stream in `stream`
  std::optional<data::Stream> stream;
  while (const std::optional<std::size_t> index = queue.take()) {
    const Job& job = plan.jobs[*index];
    nlohmann::json results;
    if (starts[*index] == Start::finished) {
      spdlog::info("job {}/{}: {}: finished earlier, reading {}", *index + 1, plan.jobs.size(), job.name,
                   (job.spec.output_dir / "results.json").string());
      if (worlds.writes()) results = finished_job(job.spec);
    } else {
      if (loaded != job.stream) {
        if (!job.started.empty()) spdlog::info("{}", job.started);  // in jobs mode `ile launch` prefixes the rank
        stream.reset();
        stream = job.load();
        loaded = job.stream;
      }
      if (plan.jobs.size() > 1) spdlog::info("job {}/{}: {}", *index + 1, plan.jobs.size(), job.name);
      results = run_job(plan, job, starts[*index], *stream, o, worlds, display);
    }
    queue.finish(*index, results.dump());
  }
  if (!worlds.merges()) return {};
  std::vector<nlohmann::json> all;
  for (const std::string& text : queue.results()) all.push_back(nlohmann::json::parse(text));
  if (plan.reduce) plan.reduce(all);
  return all;
}

VariantRun run_variant(const data::Stream& stream, const ExperimentSpec& spec, RunDisplay& display,
                       dist::World& world) {
  return learn(stream, spec, display, world, nullptr);
}

JoinedWorlds join_world(const ExperimentSpec& spec, const dist::WorldConfig& world) {
  validate(spec);  // before the config is recorded or sent to other ranks
  if (world.world_size < 1 || world.rank < 0 || world.rank >= world.world_size)
    throw SpecError("dist.rank", "rank " + std::to_string(world.rank) + " is not in a world of " +
                                     std::to_string(world.world_size));
  const bool jobs = spec.dist.mode == DistSpec::Mode::jobs;
  if (world.world_size == 1) return {dist::connect(world), dist::connect(world)};
  spdlog::info("rank {} of {}: joining the world at {}:{} (timeout {} s){}", world.rank, world.world_size,
               world.master_addr, world.master_port, world.timeout_seconds, jobs ? " to share jobs" : "");
  JoinedWorlds joined{jobs ? dist::connect(dist::WorldConfig{}) : dist::connect(world),
                      jobs ? dist::connect(world) : dist::connect(dist::WorldConfig{})};
  dist::World& ranks = jobs ? *joined.jobs : *joined.data;
  const std::vector<std::string> configs = ranks.all_gather_text("config", nlohmann::json(spec).dump());
  std::string refused;
  for (int r = 1; r < world.world_size; ++r) {
    const std::vector<std::string> differences = config_differences(
        nlohmann::json::parse(configs[0]), nlohmann::json::parse(configs[r]), Compared::between_ranks);
    if (differences.empty()) continue;
    refused += "\n  rank " + std::to_string(r) + ":";
    for (const std::string& difference : differences) refused += "\n    " + difference;
  }
  if (!refused.empty())
    throw std::runtime_error("dist: ranks must run the same config; these differ from rank 0's (rank 0 -> rank r):" +
                             refused);
  return joined;
}

namespace {

// The title of a comparison over repetitions: "over 2 runs x 3 seeds".
std::string repetitions_text(const ExperimentSpec& c) {
  const bool data_runs = c.data.runs.size() > 1;
  std::string over = data_runs ? std::to_string(c.data.runs.size()) + " runs" : "";
  if (c.seeds > 1) over += (data_runs ? " x " : "") + std::to_string(c.seeds) + " seeds";
  return over;
}

// "repetition 2/4: run 3 seed 5 (data.seed 5, train.seed 5, run.seed 5)", empty for a single repetition.
std::string repetition_started(const ExperimentSpec& c, std::size_t i, std::size_t count, const ExperimentSpec& one) {
  if (count <= 1) return {};
  return fmt::format("repetition {}/{}: {} ({})", i + 1, count, repetition_name(c, one), seed_summary(one));
}

Job repetition_job(const ExperimentSpec& c, std::size_t i, std::size_t count, const ExperimentSpec& one) {
  return {repetition_name(c, one), one, "repetition " + std::to_string(i),
          [one] { return load_stream(one); }, repetition_started(c, i, count, one)};
}

// A row of a comparison: its name, its runs' folder below output_dir, and what they learn.
struct ComparedRow {
  std::string name, folder;
  Variant variant;
};

// Each of `rows` on each repetition of `c`, in the order one process runs them, compared in
// output_dir/<stem>.md and .csv with the charts `accuracy_png` and `time_png` (if not empty).
Plan compared_plan(const ExperimentSpec& c, const std::vector<ComparedRow>& rows, const std::string& stem,
                   const std::string& title, const std::string& accuracy_png, const std::string& time_png) {
  Plan plan{stem, c.output_dir, {}, false, {stem + ".md", stem + ".csv", accuracy_png}, {}};
  if (!time_png.empty()) plan.reports.push_back(time_png);
  const std::vector<ExperimentSpec> runs = repetitions(c);
  for (std::size_t i = 0; i < runs.size(); ++i)
    for (const ComparedRow& row : rows) {
      Job job = repetition_job(c, i, runs.size(), runs[i]);
      job.name = runs.size() == 1 ? row.name : row.name + " " + repetition_name(c, runs[i]);
      job.spec.variant = row.variant;
      job.spec.output_dir = repetition_folder(c.output_dir / row.folder, c, runs[i]);
      plan.jobs.push_back(std::move(job));
    }
  plan.reduce = [dir = c.output_dir, rows, stem, title, accuracy_png,
                 time_png](const std::vector<nlohmann::json>& results) {
    std::vector<io::ComparedRun> compared;
    for (const ComparedRow& row : rows) compared.push_back({row.name, {}});
    std::string description;
    for (std::size_t index = 0; index < results.size(); ++index) {
      compared[index % rows.size()].seeds.push_back(io::run_summary(results[index]));
      description = results[index].value("stream", "");
    }
    io::write_comparison(dir, stem, compared, title + description, accuracy_png, time_png);
    spdlog::info("wrote {}", (dir / (stem + ".md")).string());
  };
  return plan;
}

}  // namespace

Plan run_plan(const ExperimentSpec& c) {
  const std::vector<ExperimentSpec> runs = repetitions(c);
  const std::string stem = c.data.runs.size() > 1 ? "runs" : "seeds";
  Plan plan{"runs", c.output_dir, {}, true, {}, {}};
  for (std::size_t i = 0; i < runs.size(); ++i) {
    Job job = repetition_job(c, i, runs.size(), runs[i]);
    job.spec.output_dir = repetition_folder(c.output_dir, c, runs[i]);  // output_dir itself for one
    if (runs.size() == 1) job.name = "the run";
    plan.jobs.push_back(std::move(job));
  }
  if (runs.size() == 1) return plan;
  plan.reports = {stem + ".md", stem + ".csv", stem + ".png"};
  plan.reduce = [dir = c.output_dir, stem, variant = c.variant.name(), over = repetitions_text(c)](
                    const std::vector<nlohmann::json>& results) {
    io::ComparedRun compared{variant, {}};
    for (const nlohmann::json& one : results) compared.seeds.push_back(io::run_summary(one));
    const std::string title = variant + " over " + over + " - " + results.back().value("stream", "");
    io::write_comparison(dir, stem, {compared}, title, stem + ".png", "");
    spdlog::info("wrote {}", (dir / (stem + ".md")).string());
  };
  return plan;
}

Plan ablation_plan(const ExperimentSpec& c, const std::vector<std::string>& variants) {
  std::vector<ComparedRow> rows;  // each variant under its own name, in its own folder
  for (const std::string& variant : variants) rows.push_back({variant, variant, Variant::parse(variant)});
  return compared_plan(c, rows, "ablation", "ablation: ", "accuracy.png", "time.png");
}

Plan forgetting_plan(const ExperimentSpec& c) {
  std::vector<ComparedRow> rows;
  for (const ForgettingProbe& probe : forgetting_probes()) rows.push_back({probe.name, probe.folder, probe.variant});
  return compared_plan(c, rows, "forgetting", "catastrophic forgetting: ", "forgetting.png", "");
}

Plan leave_one_out_plan(const ExperimentSpec& c) {
  Plan plan{"mhri", c.output_dir, {}, false, {"mhri.json", "mhri.md", "mhri.csv", "mhri.png"}, {}};
  const std::vector<ExperimentSpec> seeds = repetitions(c);
  std::vector<std::string> users;
  for (std::size_t i = 0; i < seeds.size(); ++i) {
    // Images are read when learned: a fold holds paths.
    const auto folds = std::make_shared<const std::vector<data::Stream>>(load_folds(seeds[i]));
    for (std::size_t f = 0; f < folds->size(); ++f) {
      const data::Stream& fold = (*folds)[f];
      const std::string user = fold.group_names.at(static_cast<std::size_t>(fold.test.front().group));
      Job job{c.seeds == 1 ? user : user + " seed " + std::to_string(seeds[i].seed), seeds[i],
              "fold " + std::to_string(i) + "/" + std::to_string(f), [folds, f] { return (*folds)[f]; },
              fmt::format("fold {}/{}{}: {}", f + 1, folds->size(),
                          c.seeds == 1 ? "" : fmt::format(" of seed {}/{}", i + 1, c.seeds), fold.description)};
      job.spec.output_dir = repetition_folder(c.output_dir / ("fold-" + user), c, seeds[i]);
      plan.jobs.push_back(std::move(job));
      users.push_back(user);
    }
  }
  std::vector<std::string> names;
  for (const Job& job : plan.jobs) names.push_back(job.name);
  plan.reduce = [c, users, names](const std::vector<nlohmann::json>& results) {
    std::vector<io::FoldRun> runs;
    nlohmann::json fold_results = nlohmann::json::array();
    std::vector<double> finals;
    for (std::size_t job = 0; job < results.size(); ++job) {
      const nlohmann::json& one = results[job];
      runs.push_back({names[job], io::run_summary(one)});
      const nlohmann::json& final_result = one.at("final");
      fold_results.push_back({{"fold", users[job]},
                              {"seed", one.at("config").at("run").at("seed")},
                              {"accuracy", final_result.at("accuracy")},
                              {"average_accuracy", final_result.at("average_accuracy")},
                              {"forgetting", final_result.at("forgetting")},
                              {"bwt", final_result.at("bwt")},
                              {"steps", one.at("steps").size()}});
      finals.push_back(runs.back().summary.accuracy());
    }
    const io::MeanStd summary = io::mean_std(finals);
    nlohmann::json report = {{"config", c},
                             {"seeds", c.seeds},
                             {"folds", fold_results},
                             {"accuracy_mean", summary.mean},
                             {"accuracy_std", summary.std}};
    for (const char* figure : {"average_accuracy", "forgetting", "bwt"}) {
      std::vector<double> values;
      for (const nlohmann::json& fold : fold_results)
        if (!fold.at(figure).is_null()) values.push_back(fold.at(figure).get<double>());
      const io::MeanStd m = io::mean_std(values);
      report[std::string(figure) + "_mean"] = m.mean;
      report[std::string(figure) + "_std"] = m.std;
    }
    io::write_file_atomically(c.output_dir / "mhri.json", report.dump(2) + "\n");
    io::write_folds(c.output_dir, "mhri", runs, "MHRI leave-one-user-out: " + c.variant.name());
    spdlog::info("MHRI {}: {:.2f}% ± {:.2f} over {} fold runs ({} seed(s)); wrote {}", c.variant.name(),
                 100 * summary.mean, 100 * summary.std, runs.size(), c.seeds, (c.output_dir / "mhri.md").string());
  };
  return plan;
}

}  // namespace ile::experiment
