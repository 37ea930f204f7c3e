// `ile data synth-core50`: the synthetic CORe50 generator on the command line.
#include "ile/lab/commands.h"
#include "ile/lab/synth_core50.h"

#include "cli/progress.h"
#include "cli/options.h"

#include "ile/experiment/spec.h"
#include "ile/io/output.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <fstream>
#include <memory>

namespace ile::lab {

using namespace cli;  // the product's command-line helpers

namespace {

namespace fs = std::filesystem;

// What synth-core50 writes: its class names say "synthetic_" (a real CORe50 folder is never replaced).
bool is_synthetic_core50(const fs::path& folder) {
  std::ifstream in(folder / "core50_class_names.txt");
  std::string first;
  return std::getline(in, first) && first.rfind("synthetic_", 0) == 0;
}

void synthesize(const SynthCore50Config& config, bool force, bool quiet) {
  io::StagedOutput out(config.out,
                       {"a synthetic CORe50 folder", true, is_synthetic_core50,
                        [](const fs::path&) {
                          return std::vector<std::string>{"core50_128x128", "core50_class_names.txt", "batches_filelists"};
                        }},
                       force);
  spdlog::info("writing SYNTHETIC CORe50-shaped data (not CORe50) to {}", config.out.string());
  const auto start = std::chrono::steady_clock::now();
  SynthCore50Config staged = config;
  staged.out = out.path();
  SynthCore50Summary summary;
  {
    ProgressLine line(quiet);
    summary = synth_core50(staged, ItemProgress(line, "synthetic images"));
  }
  out.commit();
  const double seconds = seconds_since(start);
  spdlog::info("wrote {} images ({} training lines in {} batches, {} test lines) and the filelists {} in {:.1f} s",
               summary.images, summary.train_lines, config.batches, summary.test_lines,
               (config.out / summary.filelists.lexically_relative(out.path())).string(), seconds);
}

}  // namespace

void add_synth_core50_command(CLI::App& data) {
  auto* synth_command = data.add_subcommand(
      "synth-core50", "write SYNTHETIC images and NICv2-style filelists in CORe50's layout, for smoke and speed runs");
  auto s = std::make_shared<SynthCore50Config>();
  synth_command->add_option("--out", s->out, "output folder")->required();
  auto synth_force = std::make_shared<bool>(false);
  add_force_flag(*synth_command, *synth_force);
  synth_command->add_option("--objects", s->objects, "objects o1..oN")->capture_default_str();
  synth_command->add_option("--sessions", s->sessions, "sessions s1..sN (s3, s7, s10 are test)")->capture_default_str();
  synth_command->add_option("--frames", s->frames, "frames per object and session")->capture_default_str();
  synth_command->add_option("--size", s->size, "image side in pixels")
      ->check(count_within(8, 1024))
      ->capture_default_str();
  synth_command->add_option("--batches", s->batches, "training batches (folder NIC_v2_<batches>)")->capture_default_str();
  synth_command->add_option("--seed", s->seed, "seed of the batch order")
      ->check(count_within(0, experiment::kMaxSeed))
      ->capture_default_str();
  auto synth_quiet = std::make_shared<bool>(false);
  synth_command->add_flag("--quiet", *synth_quiet, "no progress line");
  synth_command->callback([s, synth_force, synth_quiet] { synthesize(*s, *synth_force, *synth_quiet); });
}

}  // namespace ile::lab
