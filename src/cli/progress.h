#pragma once
#include "ile/data/progress.h"
#include "ile/experiment/runner.h"

#include <chrono>
#include <optional>
#include <string>
#include <vector>

// Progress of long work on stderr, with items/s and ETAs. Step lines and results are logged as before.
namespace ile::cli {

// On a terminal: one line rewritten in place, at most 5 times a second. Elsewhere (CI, nohup, a log file): a
// plain log line at most every 30 s. Quiet: nothing.
class ProgressLine {
 public:
  explicit ProgressLine(bool quiet);
  ~ProgressLine();
  ProgressLine(const ProgressLine&) = delete;
  ProgressLine& operator=(const ProgressLine&) = delete;
  // Shows `text` unless the line was shown too recently; on a terminal, `at_once` (a phase's start) always shows.
  void show(const std::string& text, bool at_once = false);
  // Wipes a terminal line, so that the next log line starts on a clean line.
  void clear();

 private:
  bool quiet_;
  bool terminal_;
  bool shown_ = false;  // a terminal line is on screen
  std::optional<std::chrono::steady_clock::time_point> last_;  // none yet on a terminal: the first shows at once
};

// "1:05:09" or "4:07"; "?" for an unknown duration.
std::string format_duration(std::optional<double> seconds);

// A counted job (data pack, synth-core50): "packed 1200/5000 images, 340/s, ETA 0:11".
class ItemProgress {
 public:
  ItemProgress(ProgressLine& line, std::string what);
  void operator()(std::size_t done, std::size_t total);

 private:
  ProgressLine& line_;
  std::string what_;
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
};

enum class RunPhase { describe, features, head, finetune, reembed, test };

// A run's ETAs: the cost model's work of each step (experiment::StepWork, as `ile bench project-core50` uses
// it) times the seconds per item of each phase that this run measures as it goes.
class RunProgress {
 public:
  RunProgress(ProgressLine& line, experiment::RunOutline outline);
  // The callback that the loop of `phase` calls.
  data::Progress reporter(RunPhase phase);
  // After a step's last phase: wipes the line before the step is logged; the next phase is the next step's.
  void step_done();

 private:
  void advance(RunPhase phase, std::size_t done, std::size_t total);
  // Seconds per item of `phase` as measured so far (describing stands in for re-embedding, features and test
  // until those are measured); nullopt before any is.
  std::optional<double> cost(RunPhase phase) const;
  std::size_t items(std::size_t step, RunPhase phase) const;
  // Seconds for the phases of `step` after `after` (all of them when `after` is nullopt).
  std::optional<double> predicted(std::size_t step, std::optional<RunPhase> after) const;

  ProgressLine& line_;
  experiment::RunOutline outline_;
  std::size_t step_;
  std::vector<double> seconds_;  // per phase: measured seconds and the items they covered
  std::vector<double> items_;
  std::size_t last_done_ = 0;
  std::chrono::steady_clock::time_point last_time_;
};

// The RunDisplay of the commands that learn: a RunProgress on a ProgressLine of its own for each run begun.
class ProgressDisplay : public experiment::RunDisplay {
 public:
  explicit ProgressDisplay(bool quiet) : quiet_(quiet) {}
  experiment::PhaseProgress begin(const experiment::RunOutline& outline) override;
  void step_done() override;

 private:
  bool quiet_;
  std::optional<ProgressLine> line_;
  std::optional<RunProgress> progress_;  // on line_
};

}  // namespace ile::cli
