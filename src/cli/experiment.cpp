#include "experiment.h"

#include "distributed.h"
#include "progress.h"
#include "runtime.h"

#include "ile/data/clock.h"
#include "ile/dist/jobs.h"
#include "ile/encoders/cpu_isa.h"
#include "ile/experiment/pipeline.h"
#include "ile/io/atomic_file.h"
#include "ile/io/report.h"
#include "ile/io/results.h"
#include "ile/io/run_folder.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <fstream>
#include <memory>
#include <optional>

namespace ile::cli {

namespace fs = std::filesystem;

namespace {

// "3", "0-9" or "0,3,5-7": distinct runs in the order given.
std::vector<int> parse_data_runs(const std::string& text) {
  const auto number = [&text](const std::string& part) {
    std::size_t used = 0;
    long value = -1;
    try {
      value = std::stol(part, &used);
    } catch (const std::exception&) {
    }
    if (part.empty() || used != part.size() || value < 0 || value > 1000000 || part[0] == '+' || part[0] == '-')
      throw std::invalid_argument("'" + text + "' is not a run, a range A-B or a comma-separated list of them");
    return static_cast<int>(value);
  };
  std::vector<int> runs;
  std::size_t begin = 0;
  while (begin <= text.size()) {
    const std::size_t comma = std::min(text.find(',', begin), text.size());
    const std::string part = text.substr(begin, comma - begin);
    const std::size_t dash = part.find('-', 1);
    const int first = number(part.substr(0, dash));
    const int last = dash == std::string::npos ? first : number(part.substr(dash + 1));
    if (last < first) throw std::invalid_argument("'" + part + "': a range runs upwards, as in 0-9");
    for (int run = first; run <= last; ++run) {
      if (std::find(runs.begin(), runs.end(), run) != runs.end())
        throw std::invalid_argument("'" + text + "' gives run " + std::to_string(run) + " twice");
      runs.push_back(run);
    }
    begin = comma + 1;
  }
  return runs;
}

}  // namespace

void add_experiment_options(CLI::App& run, ExperimentOptions& o, DataAliases aliases) {
  experiment::ExperimentSpec& c = o.spec;
  const bool core50 = aliases == DataAliases::core50;
  const auto name = [](const std::string& option, bool alias) {
    return "--data." + option + (alias ? ",--" + option : "");
  };
  run.add_option("--data.source", c.data.source, "fashion_mnist, manifest, core50 or mhri (ile bench mhri)")
      ->check(CLI::IsMember({"fashion_mnist", "manifest", "core50", "mhri"}))
      ->capture_default_str();
  run.add_option("--data.manifest", c.data.manifest,
                 "manifest CSV (path,label,split,batch[,group]) for data.source = manifest");
  run.add_option(name("root", aliases != DataAliases::none), c.data.core50.root,
                 "core50: folder that contains core50_128x128/ (or is it); mhri: folder of <user>/<label>/<image>");
  run.add_option(name("filelists", core50), c.data.core50.filelists,
                 "core50: the official batches_filelists folder (or one holding the scenario folders)");
  run.add_option(name("scenario", core50), c.data.core50.scenario,
                 "core50: ni, nc, nic, nicv2_79, nicv2_196, nicv2_391 (or nicv2_<N>)")
      ->check([](const std::string& scenario) {
        try {
          data::core50_scenario(scenario);
          return std::string();
        } catch (const std::invalid_argument& e) {
          return std::string(e.what());
        }
      })
      ->capture_default_str();
  run.add_option_function<std::string>(
         name("run", core50),
         [&c](const std::string& text) { c.data.runs = parse_data_runs(text); },
         "core50: run<N> of the scenario; several (0-9, or 0,3,5) are learned one after another into run-<N>/ "
         "and compared in runs.md (each a job of its own with --dist.mode jobs)")
      ->check([](const std::string& text) {
        try {
          parse_data_runs(text);
          return std::string();
        } catch (const std::invalid_argument& e) {
          return std::string(e.what());
        }
      })
      ->default_str("0");
  run.add_option("--data.label_level", c.data.core50.label_level,
                 "core50: object (50 labels, as listed) or category (10, from the path's object)")
      ->check(CLI::IsMember({"object", "category"}))
      ->capture_default_str();
  run.add_option("--data.allow_missing", c.data.core50.allow_missing,
                 "core50: skip listed images that are missing, with a counted warning, instead of failing")
      ->capture_default_str();
  run.add_option("--data.class_names", c.data.core50.class_names,
                 "core50: names file, one per label (empty = core50_class_names.txt beside the lists or images)");
  run.add_option("--data.pack", c.data.pack,
                 "HDF5 pack from `ile data pack` of the image folder (core50_128x128/, the mhri root or the "
                 "manifest's folder): read images from it instead of files, same results");
  run.add_option("--data.test_subsample", c.data.test_subsample,
                 "score intermediate steps on every n-th test sample (20 = CORe50's reduced test set)")
      ->check(count_within(1, 1e6))
      ->capture_default_str();
  run.add_option("--data.full_test_at_end", c.data.full_test_at_end,
                 "score the last step on the whole test set (and on the subsample, for comparison)")
      ->capture_default_str();
  run.add_option("--data.dir", c.data.fashion.dir, "folder of the Fashion-MNIST IDX .gz files")->capture_default_str();
  run.add_option("--data.classes_per_batch", c.data.fashion.classes_per_batch, "fashion_mnist: new classes per batch")
      ->check(count_within(1, 1e4))
      ->capture_default_str();
  run.add_option("--data.train_per_class", c.data.fashion.train_per_class, "fashion_mnist: training images per class (0 = all)")
      ->check(count_within(0, 1e7))
      ->capture_default_str();
  run.add_option("--data.test_per_class", c.data.fashion.test_per_class, "fashion_mnist: test images per class (0 = all)")
      ->check(count_within(0, 1e7))
      ->capture_default_str();
  run.add_option("--data.seed", c.data.fashion.seed, "fashion_mnist: seed of the in-batch shuffle")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  run.add_option("--descriptor.kind", c.descriptor.kind, "raw, hc_rgb, hog, bow_orb, mobilenet_v2, resnet50 or vgg16")
      ->check(CLI::IsMember(descriptors::descriptor_kinds()))
      ->capture_default_str();
  run.add_option("--descriptor.size", c.descriptor.size,
                 "resize side before describing (0 = the kind's default: raw as stored, hog 64, bow_orb 128)")
      ->check(count_within(0, 4096))
      ->capture_default_str();
  run.add_option("--descriptor.vocabulary", c.descriptor.vocabulary, "bow_orb: vocabulary from `ile vocab build`");
  run.add_option("--encoder.weights", c.descriptor.encoder.weights,
                 "CNN kinds: ILE weight file from scripts/convert_torchvision.py (empty = seeded random init)");
  run.add_option("--encoder.input_size", c.descriptor.encoder.input_size, "CNN kinds: input side in pixels")
      ->check(count_within(32, 1024))
      ->capture_default_str();
  run.add_option("--encoder.normalize", c.descriptor.encoder.normalize, "CNN kinds: L2-normalise embeddings")
      ->capture_default_str();
  run.add_option("--encoder.gap512", c.descriptor.encoder.gap512,
                 "vgg16: embed the pooled conv features (512) instead of fc7 (4096)")
      ->capture_default_str();
  run.add_option("--encoder.channels_last", c.descriptor.encoder.channels_last,
                 "CNN kinds: channels_last memory layout (faster on CPU, same results)")
      ->capture_default_str();
  run.add_option("--encoder.optimize_inference", c.descriptor.encoder.optimize_inference,
                 "CNN kinds: describe with the network compiled to oneDNN primitives (BatchNorm folded, "
                 "activations and residual sums fused into the convolutions; mobilenet_v2 and resnet50; about "
                 "1.7-2x faster than eager mobilenet_v2, embeddings differ by float rounding)")
      ->capture_default_str();
  run.add_option("--encoder.batch_size", c.descriptor.encoder.batch_size, "CNN kinds: images per forward pass")
      ->check(count_within(1, 1e5))
      ->capture_default_str();
  run.add_option_function<std::string>(
         "--learner.variant", [&c](const std::string& name) { c.variant = experiment::Variant::parse(name); },
         "off, off+r, inc, inc+d (memory.cap applies), inc+r, inc+d+r (finetune a CNN after each batch) "
         "or softmax (incremental softmax regression on fixed descriptors)")
      ->check(CLI::IsMember(experiment::variant_names()))
      ->default_str(c.variant.name());
  run.add_option("--train.head_epochs", c.train.finetune.head_epochs, "+r phase 1: epochs on the head, backbone frozen")
      ->check(count_within(0, 1e5))
      ->capture_default_str();
  run.add_option("--train.head_lr", c.train.finetune.head_lr, "+r phase 1: SGD learning rate")
      ->check(within(0, 1e3, "("))
      ->capture_default_str();
  run.add_option("--train.all_epochs", c.train.finetune.all_epochs, "+r phase 2: epochs on all layers")
      ->check(count_within(0, 1e5))
      ->capture_default_str();
  run.add_option("--train.all_lr", c.train.finetune.all_lr, "+r phase 2: SGD learning rate")
      ->check(within(0, 1e3, "("))
      ->capture_default_str();
  run.add_option("--train.offline_epochs", c.train.offline_epochs, "off+r: epochs on all layers over all training data")
      ->check(count_within(0, 1e5))
      ->capture_default_str();
  run.add_option("--train.offline_lr", c.train.offline_lr, "off+r: SGD learning rate")
      ->check(within(0, 1e3, "("))
      ->capture_default_str();
  run.add_option("--train.batch_size", c.train.finetune.batch_size, "views per SGD step (changes results)")
      ->check(count_within(2, 4096))
      ->capture_default_str();
  run.add_option("--train.momentum", c.train.finetune.momentum, "SGD momentum (the thesis says only SGD)")
      ->check(within(0, 1, ")"))
      ->capture_default_str();
  run.add_option("--train.weight_decay", c.train.finetune.weight_decay, "SGD weight decay")
      ->check(within(0, 1e3))
      ->capture_default_str();
  run.add_option("--train.seed", c.train.finetune.seed, "seed of the minibatch order and of augmentation")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  run.add_option("--train.augment", c.train.finetune.augment, "random horizontal flips in phase 2")->capture_default_str();
  run.add_option("--memory.cap", c.memory.cap, "clusters kept per label, S, for the +d variants (0 = unlimited)")
      ->check(count_within(0, 1e7))
      ->capture_default_str();
  run.add_option_function<std::string>(
         "--memory.policy", [&c](const std::string& name) { c.memory.policy = memory::parse_policy(name); },
         "closest, combination or random: how a full label is shrunk")
      ->check(CLI::IsMember(memory::policy_names()))
      ->default_str(memory::policy_name(c.memory.policy));
  run.add_option_function<std::string>(
         "--memory.metric", [&c](const std::string& name) { c.memory.metric = memory::parse_metric(name); },
         "euclidean, cosine or bhattacharyya")
      ->check(CLI::IsMember(memory::metric_names()))
      ->default_str(memory::metric_name(c.memory.metric));
  run.add_option("--memory.k", c.memory.k, "neighbours voting in k-NN")
      ->check(count_within(1, 1e6))
      ->capture_default_str();
  run.add_option("--memory.n_updates", c.memory.n_updates, "combination: every n-th full insert removes the worst cluster")
      ->check(count_within(1, 1e9))
      ->capture_default_str();
  run.add_option("--memory.unknown_distance", c.memory.unknown_distance,
                 "predict `unknown` when the nearest centroid is farther than this (0 = off)")
      ->check(within(0, 1e30))
      ->capture_default_str();
  run.add_option("--run.seed", c.seed, "seed of the random memory policy and of a CNN's random init")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  add_threads_option(run, c.threads, "--run.threads");
  run.add_option("--checkpoint.every", c.checkpoint_every,
                 "ile run / bench core50: write a checkpoint after every n batches and after the last (0 = never)")
      ->check(count_within(0, 1e9))
      ->capture_default_str();
  run.add_option("--checkpoint.keep", c.checkpoint_keep, "newest checkpoints kept in output.dir/checkpoints")
      ->check(count_within(1, 1e6))
      ->capture_default_str();
  run.add_option("--output.dir", c.output_dir, "folder for results.json, steps.csv and accuracy.png")
      ->capture_default_str();
  run.add_flag("--quiet", o.quiet,
               "no progress line (on a terminal one line with views/s and the ETAs of the phase, the step and "
               "the run; elsewhere a log line every 30 s)");
}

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

// What each step of `learned` will describe, finetune on and test, for the run's ETA (progress.h).
std::vector<StepPlan> step_plans(const data::Stream& learned, const experiment::Pipeline& p,
                                 const experiment::Variant& v, const eval::TestSchedule& schedule,
                                 std::size_t first_step) {
  std::vector<std::size_t> views_of_label;
  std::vector<StepPlan> plans;
  const std::size_t steps = learned.train_batches.size();
  const std::size_t subsample = std::max<std::size_t>(1, schedule.subsample);
  const std::size_t reduced = (learned.test.size() + subsample - 1) / subsample;
  const std::size_t cap = p.memory.cap;
  for (std::size_t s = 0; s < steps; ++s) {
    const data::Batch& batch = learned.train_batches[s];
    for (const data::Sample& sample : batch) {
      const auto label = static_cast<std::size_t>(sample.label);
      if (views_of_label.size() <= label) views_of_label.resize(label + 1, 0);
      ++views_of_label[label];
    }
    StepPlan plan;
    plan.batch_views = batch.size();
    if (v.retrains && !v.softmax()) {
      for (std::size_t views : views_of_label) plan.stored_views += cap > 0 ? std::min(cap, views) : views;
      plan.train_views = v.retrains_on == learner::RetrainData::batch ? batch.size() : plan.stored_views;
    }
    const bool changed = s == first_step || v.retrains;  // the test descriptors are stale
    const bool last = s + 1 == steps;
    if (subsample == 1)
      plan.test_views = changed ? learned.test.size() : 0;
    else
      plan.test_views = (changed ? reduced : 0) + (last && schedule.full_at_end ? learned.test.size() : 0);
    plans.push_back(plan);
  }
  return plans;
}

}  // namespace

nlohmann::json runtime_json(int threads) {
  return {{"threads", threads},
          {"threads_follow_load", threads_follow_load()},
          {"ranks", dist::world().size()},
          {"allocator", allocator_summary()},
          {"denormals", flush_denormals() ? "flushed to zero" : "kept"},
          {"onednn_isa", encoders::onednn_cpu_isa()}};
}

VariantRun run_variant(const data::Stream& stream, const experiment::ExperimentSpec& spec, bool quiet,
                       Checkpointing* checkpointing) {
  reset_peak_rss();
  const experiment::Variant& v = spec.variant;
  const std::string variant = v.name();
  experiment::Pipeline p = experiment::build_pipeline(spec, stream);
  learner::Learner& learner = *p.learner;
  train::TwoPhaseFinetuner* finetuner = p.updater.get();
  if (p.softmax && checkpointing) {
    if (checkpointing->resume) throw CLI::ValidationError("--resume", "the softmax baseline has no checkpoints");
    spdlog::warn("the softmax baseline writes no checkpoints");
    checkpointing = nullptr;
  }
  eval::RunRecord resumed;
  if (checkpointing && checkpointing->resume) {
    io::restore_checkpoint(*checkpointing->resume, learner, finetuner);
    resumed = checkpointing->resume->record;
  }

  const data::Stream& learned = *p.stream;
  const eval::TestSchedule schedule = experiment::test_schedule(spec);
  spdlog::info("{}: {}, descriptor {}", variant, learned.description, p.descriptor->summary());
  const std::size_t steps = learned.train_batches.size();
  ProgressLine line(quiet);
  RunProgress progress(line, variant, step_plans(learned, p, v, schedule, resumed.steps.size()),
                       resumed.steps.size(), p.finetune.head_epochs, p.finetune.all_epochs);
  learner.set_progress({progress.reporter(RunPhase::describe), progress.reporter(RunPhase::reembed)});
  if (finetuner)
    finetuner->set_progress({progress.reporter(RunPhase::features), progress.reporter(RunPhase::head),
                             progress.reporter(RunPhase::finetune)});
  VariantRun run{variant, {}, p.descriptor->summary(), 0, 0};
  run.record = eval::run_stream(learned, learner, [&](const eval::StepRecord& s, const eval::RunRecord& so_far) {
    progress.step_done();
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
      const std::filesystem::path file = checkpointing->folder.save(
          io::capture_checkpoint(learner, finetuner, checkpointing->config, variant, learned.label_names, so_far));
      spdlog::info("checkpoint {} ({:.1f} MB, {:.2f} s)", file.string(), std::filesystem::file_size(file) / 1e6,
                   seconds_since(start));
    }
  }, schedule, std::move(resumed), progress.reporter(RunPhase::test));
  run.network_mb = experiment::network_mb(p);
  run.peak_rss_mb = peak_rss_mb();
  return run;
}

nlohmann::json memory_table(const VariantRun& run) {
  const double stored = run.record.steps.empty() ? 0.0 : run.record.steps.back().stored_bytes / 1e6;
  return {{"stored_mb", stored}, {"network_mb", run.network_mb}, {"peak_rss_mb", run.peak_rss_mb}};
}

void add_resume_option(CLI::App& command, ExperimentOptions& o) {
  command.add_option("--resume", o.resume,
                     "continue the run whose output.dir is DIR from its newest valid checkpoint (give the same "
                     "config: a difference that changes results is refused)");
  command.add_flag("--overwrite", o.overwrite,
                   "start afresh in an output.dir that holds an earlier run, removing that run's files "
                   "(results.json, steps.csv, accuracy.png, checkpoints/step-N.h5; nothing else)");
}

void add_seeds_option(CLI::App& command, experiment::ExperimentSpec& spec) {
  command
      .add_option("--seeds", spec.seeds,
                  "runs per variant: the i-th (from 0) moves run.seed, train.seed and data.seed by i, writes "
                  "into seed-<run.seed>/ and the reports give the mean and std over the runs")
      ->check(count_within(1, 1000))
      ->capture_default_str();
}

void log_repetition(const experiment::ExperimentSpec& spec, std::size_t i, std::size_t count,
                    const experiment::ExperimentSpec& one) {
  if (count > 1)
    spdlog::info("repetition {}/{}: {} (run.seed {}, train.seed {}, data.seed {})", i + 1, count,
                 experiment::repetition_name(spec, one), one.seed, one.train.finetune.seed, one.data.fashion.seed);
}

std::string for_each_repetition(
    const experiment::ExperimentSpec& spec,
    const std::function<void(const experiment::ExperimentSpec&, const data::Stream&)>& learn) {
  std::string description;
  const std::vector<experiment::ExperimentSpec> runs = experiment::repetitions(spec);
  for (std::size_t i = 0; i < runs.size(); ++i) {
    log_repetition(spec, i, runs.size(), runs[i]);
    const data::Stream stream = experiment::load_stream(runs[i]);
    description = stream.description;
    learn(runs[i], stream);
  }
  return description;
}

namespace {

// --resume DIR: the run continues in DIR, and another --output.dir or --overwrite contradicts that.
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

// What run_one checks of its locked output.dir before it learns: a `checkpoints` path it can write, and that a
// fresh run replaces an earlier one only with --overwrite. `resume_folder` is what --resume takes to continue
// this run (output.dir, or the --seeds parent folder).
void require_usable(const io::RunFolder& folder, const ExperimentOptions& o, const fs::path& resume_folder) {
  const experiment::ExperimentSpec& c = o.spec;
  if (const fs::path checkpoints = c.output_dir / "checkpoints";
      c.checkpoint_every > 0 && fs::exists(checkpoints) && !fs::is_directory(checkpoints))
    throw std::runtime_error(checkpoints.string() + ": is not a folder, so no checkpoint can be written there; "
                             "move it away or give --checkpoint.every 0");
  if (!o.resume.empty() || o.overwrite) return;
  if (const std::vector<fs::path> earlier = folder.earlier_run_files(); !earlier.empty())
    throw std::runtime_error("output.dir " + c.output_dir.string() + " holds an earlier run (" +
                             earlier.front().lexically_relative(c.output_dir).string() +
                             (earlier.size() > 1 ? " and " + std::to_string(earlier.size() - 1) + " more" : "") +
                             "): give --resume " + resume_folder.string() +
                             " to continue it, --overwrite to replace it, or another output.dir");
}

nlohmann::json run_one(const CLI::App& command, const ExperimentOptions& o, const fs::path& resume_folder) {
  const experiment::ExperimentSpec& c = o.spec;
  const int threads = configure_threads(c.threads);
  // Everything that can be checked before the run is, so that a bad input fails before anything is written.
  const data::Stream stream = experiment::load_stream(c);
  // Of several ranks only rank 0 writes (and locks output.dir); the others read a checkpoint to resume.
  const bool writes = dist::world().is_root();
  std::optional<io::RunFolder> folder;
  if (writes) {
    folder.emplace(c.output_dir);
    require_usable(*folder, o, resume_folder);
  }
  Checkpointing checkpointing{io::CheckpointFolder(c.output_dir / "checkpoints", c.checkpoint_keep),
                              writes ? c.checkpoint_every : 0, nlohmann::json(c), std::nullopt};
  if (!o.resume.empty()) {
    auto found = checkpointing.folder.newest_valid([](const std::filesystem::path& file, const std::string& why) {
      spdlog::warn("skipping checkpoint {}: {}", file.string(), why);
    });
    if (!found) throw std::runtime_error("no valid checkpoint in " + checkpointing.folder.dir().string());
    const std::vector<std::string> differences =
        io::result_changing_differences(found->second.config, checkpointing.config);
    if (!differences.empty()) {
      std::string list;
      for (const std::string& difference : differences) list += "\n  " + difference;
      throw std::runtime_error("refusing to resume from " + found->first.string() +
                               ": the config differs in what changes results (checkpoint -> now):" + list);
    }
    spdlog::info("resuming from {} after {} batches", found->first.string(), found->second.record.steps.size());
    checkpointing.resume = std::move(found->second);
    // A failed resumed run must leave no results.json behind: the one there may be of an earlier end.
    if (writes) fs::remove(c.output_dir / "results.json");
  } else if (writes && o.overwrite && !folder->earlier_run_files().empty()) {
    spdlog::warn("--overwrite: removed {} file(s) of an earlier run in {}", folder->remove_earlier_run(),
                 c.output_dir.string());
  }
  std::string name = command.get_name();  // "run", or "bench core50"
  for (const CLI::App* parent = command.get_parent(); parent != nullptr && parent->get_parent() != nullptr;
       parent = parent->get_parent())
    name = parent->get_name() + " " + name;
  spdlog::info("ile {}: {} thread(s){}{}, output in {}", name, threads,
               threads_follow_load() ? " (auto: following the load)" : "",
               dist::world().size() > 1 ? fmt::format(" on each of {} ranks", dist::world().size()) : "",
               c.output_dir.string());
  const VariantRun run = run_variant(stream, c, o.quiet, &checkpointing);
  if (!writes) return {};
  const nlohmann::json context = {{"config", checkpointing.config},
                                  {"stream", stream.description},
                                  {"descriptor", run.descriptor},
                                  {"memory", memory_table(run)},
                                  {"runtime", runtime_json(threads)}};
  nlohmann::json results =
      io::write_run_outputs(c.output_dir, run.record, context, run.variant + " - " + stream.description);
  const eval::ContinualSummary figures = eval::summarize(eval::accuracy_matrix(run.record));
  const auto percent = [](const std::optional<double>& v) -> std::string {
    return v ? fmt::format("{:.2f}%", 100 * *v) : "–";
  };
  spdlog::info("final accuracy {:.2f}% (average over experiences {}, forgetting {}, BWT {}) after {} steps in "
               "{:.1f} s; wrote {}",
               run.record.steps.empty() ? 0.0 : 100 * run.record.steps.back().evaluation.accuracy,
               percent(figures.average_accuracy), percent(figures.forgetting), percent(figures.bwt),
               run.record.steps.size(), run.record.seconds, (c.output_dir / "results.json").string());
  return results;
}

// A repetition's results.json from an earlier run, refused (naming it) unless it ran what `one` would run.
nlohmann::json finished_repetition(const experiment::ExperimentSpec& one) {
  const fs::path file = one.output_dir / "results.json";
  nlohmann::json results = io::read_json_file(file);
  try {
    io::run_summary(results);
    const std::vector<std::string> differences =
        io::result_changing_differences(results.at("config"), nlohmann::json(one));
    if (!differences.empty()) {
      std::string list;
      for (const std::string& difference : differences) list += "\n  " + difference;
      throw std::runtime_error("it ran another config than this command gives (then -> now):" + list);
    }
  } catch (const std::exception& e) {
    throw std::runtime_error(file.string() + ": " + e.what());
  }
  return results;
}

}  // namespace

nlohmann::json run_experiment(const CLI::App& command, const ExperimentOptions& given) {
  ExperimentOptions o = resolve_resume(command, given);
  const experiment::ExperimentSpec& c = o.spec;
  const std::unique_ptr<dist::World> sharing = join_world(command, c);
  if (!dist::world().is_root()) o.quiet = true;
  // In data mode only rank 0 writes; in jobs mode each rank writes the repetitions it learns, and rank 0 of the
  // sharing world merges.
  const bool merges = dist::world().is_root() && sharing->is_root();
  const std::vector<experiment::ExperimentSpec> specs = experiment::repetitions(c);
  std::vector<ExperimentOptions> runs;
  for (const experiment::ExperimentSpec& spec : specs) runs.push_back({spec, {}, false, o.quiet});
  std::vector<nlohmann::json> finished(runs.size());
  std::vector<std::string> names;
  if (runs.size() == 1) {
    runs[0] = o;  // learns in output.dir itself, and --resume needs its checkpoint
    names.push_back("the run");
  }
  // Of several, every repetition's folder is checked, and a finished one read back, before the first learns.
  for (std::size_t i = 0; runs.size() > 1 && i < runs.size(); ++i) {
    ExperimentOptions& one = runs[i];
    names.push_back(experiment::repetition_name(c, one.spec));
    one.spec.output_dir = experiment::repetition_folder(c.output_dir, c, one.spec);
    one.overwrite = o.overwrite;
    if (!o.resume.empty()) {  // a finished one is read back, one with a checkpoint continues, others start
      if (fs::exists(one.spec.output_dir / "results.json")) {
        finished[i] = finished_repetition(one.spec);
        continue;
      }
      if (!io::CheckpointFolder(one.spec.output_dir / "checkpoints", c.checkpoint_keep).all().empty())
        one.resume = one.spec.output_dir;
      else
        one.overwrite = true;  // interrupted before its first checkpoint: leftovers of that start are replaced
    }
    if (merges) require_usable(io::RunFolder(one.spec.output_dir), one, c.output_dir);
  }
  dist::JobQueue queue(*sharing, "runs", names);
  while (const std::optional<std::size_t> job = queue.take()) {
    nlohmann::json results = finished[*job];
    if (!results.is_null()) {
      spdlog::info("repetition {}/{}: {}: finished earlier, reading {}", *job + 1, runs.size(), names[*job],
                   (runs[*job].spec.output_dir / "results.json").string());
    } else {
      log_repetition(c, *job, runs.size(), runs[*job].spec);  // in jobs mode `ile launch` prefixes the rank
      results = run_one(command, runs[*job], c.output_dir);
    }
    queue.finish(*job, results.dump());
  }
  if (!merges) return {};
  const std::vector<std::string> texts = queue.results();
  const nlohmann::json last = nlohmann::json::parse(texts.back());
  if (runs.size() == 1) return last;
  const std::string variant = c.variant.name();
  io::ComparedRun compared{variant, {}};
  for (const std::string& text : texts) compared.seeds.push_back(io::run_summary(nlohmann::json::parse(text)));
  const bool data_runs = c.data.runs.size() > 1;
  const std::string stem = data_runs ? "runs" : "seeds";
  std::string over = data_runs ? std::to_string(c.data.runs.size()) + " runs" : "";
  if (c.seeds > 1) over += (data_runs ? " x " : "") + std::to_string(c.seeds) + " seeds";
  const std::string title = variant + " over " + over + " - " + last.value("stream", "");
  io::write_comparison(c.output_dir, stem, {compared}, title, stem + ".png", "");
  spdlog::info("wrote {}", (c.output_dir / (stem + ".md")).string());
  return last;
}

}  // namespace ile::cli
