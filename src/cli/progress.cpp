#include "progress.h"
#include "options.h"

#include <spdlog/spdlog.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace ile::cli {

namespace {

constexpr std::size_t kPhases = 6;

std::size_t index(RunPhase phase) { return static_cast<std::size_t>(phase); }

}  // namespace

// A terminal shows the first line at once; a log gets its first line after 30 s, so short jobs add none.
ProgressLine::ProgressLine(bool quiet) : quiet_(quiet), terminal_(isatty(STDERR_FILENO) == 1) {
  if (!terminal_) last_ = std::chrono::steady_clock::now();
}

ProgressLine::~ProgressLine() { clear(); }

void ProgressLine::show(const std::string& text, bool at_once) {
  if (quiet_) return;
  if (last_ && !(terminal_ && at_once) && seconds_since(*last_) < (terminal_ ? 0.2 : 30.0)) return;
  last_ = std::chrono::steady_clock::now();
  if (terminal_) {
    std::fprintf(stderr, "\r\033[K%s", text.c_str());
    std::fflush(stderr);
    shown_ = true;
  } else {
    spdlog::info("{}", text);
  }
}

void ProgressLine::clear() {
  if (!shown_) return;
  std::fprintf(stderr, "\r\033[K");
  std::fflush(stderr);
  shown_ = false;
}

std::string format_duration(std::optional<double> seconds) {
  if (!seconds || !std::isfinite(*seconds)) return "?";
  const long total = std::lround(std::max(0.0, *seconds));
  char text[32];
  if (total >= 3600)
    std::snprintf(text, sizeof text, "%ld:%02ld:%02ld", total / 3600, total / 60 % 60, total % 60);
  else
    std::snprintf(text, sizeof text, "%ld:%02ld", total / 60, total % 60);
  return text;
}

ItemProgress::ItemProgress(ProgressLine& line, std::string what) : line_(line), what_(std::move(what)) {}

void ItemProgress::operator()(std::size_t done, std::size_t total) {
  const double seconds = seconds_since(start_);
  const double rate = seconds > 0 ? double(done) / seconds : 0;
  line_.show(fmt::format("{} {}/{} ({:.0f}%), {:.0f}/s, ETA {}", what_, done, total,
                         total == 0 ? 100.0 : 100.0 * double(done) / double(total), rate,
                         format_duration(rate > 0 ? std::optional(double(total - done) / rate) : std::nullopt)));
}

RunProgress::RunProgress(ProgressLine& line, experiment::RunOutline outline)
    : line_(line),
      outline_(std::move(outline)),
      step_(outline_.first_step),
      seconds_(kPhases, 0.0),
      items_(kPhases, 0.0),
      last_time_(std::chrono::steady_clock::now()) {}

data::Progress RunProgress::reporter(RunPhase phase) {
  return [this, phase](std::size_t done, std::size_t total) { advance(phase, done, total); };
}

void RunProgress::step_done() {
  line_.clear();
  ++step_;
}

std::optional<double> RunProgress::cost(RunPhase phase) const {
  const std::size_t p = index(phase);
  if (items_[p] > 0) return seconds_[p] / items_[p];
  if (phase == RunPhase::head) return 0.0;  // a linear layer on stored features: small beside the rest
  if (phase == RunPhase::finetune) return std::nullopt;
  const std::size_t describe = index(RunPhase::describe);
  if (items_[describe] > 0) return seconds_[describe] / items_[describe];
  return std::nullopt;
}

std::size_t RunProgress::items(std::size_t step, RunPhase phase) const {
  const experiment::StepWork& s = outline_.steps[step];
  switch (phase) {
    case RunPhase::describe: return s.batch_views;
    case RunPhase::features: return s.train_views;
    case RunPhase::head: return s.train_views * static_cast<std::size_t>(outline_.head_epochs);
    case RunPhase::finetune: return s.train_views * static_cast<std::size_t>(outline_.all_epochs);
    case RunPhase::reembed: return s.reembedded_views;
    case RunPhase::test: return s.described_test_views;
  }
  return 0;
}

std::optional<double> RunProgress::predicted(std::size_t step, std::optional<RunPhase> after) const {
  double seconds = 0;
  for (std::size_t p = after ? index(*after) + 1 : 0; p < kPhases; ++p) {
    const auto phase = static_cast<RunPhase>(p);
    const std::size_t n = items(step, phase);
    if (n == 0) continue;
    const std::optional<double> c = cost(phase);
    if (!c) return std::nullopt;
    seconds += double(n) * *c;
  }
  return seconds;
}

void RunProgress::advance(RunPhase phase, std::size_t done, std::size_t total) {
  const auto now = std::chrono::steady_clock::now();
  if (done > last_done_) {  // a start (done = 0) only sets the clock
    seconds_[index(phase)] += std::chrono::duration<double>(now - last_time_).count();
    items_[index(phase)] += double(done - last_done_);
  }
  last_done_ = done;
  last_time_ = now;
  if (step_ >= outline_.steps.size()) return;

  const std::optional<double> unit = cost(phase);
  const std::optional<double> phase_left =
      unit ? std::optional(double(total - done) * *unit) : std::nullopt;
  std::optional<double> step_left;
  if (const std::optional<double> rest = predicted(step_, phase); phase_left && rest) step_left = *phase_left + *rest;
  std::optional<double> run_left = step_left;
  for (std::size_t s = step_ + 1; s < outline_.steps.size() && run_left; ++s) {
    const std::optional<double> step_seconds = predicted(s, std::nullopt);
    run_left = step_seconds ? std::optional(*run_left + *step_seconds) : std::nullopt;
  }

  std::string what;
  switch (phase) {
    case RunPhase::describe: what = "describe"; break;
    case RunPhase::features: what = "phase 1 features"; break;
    case RunPhase::head: what = "phase 1 head"; break;
    case RunPhase::finetune: {
      const auto epochs = static_cast<std::size_t>(outline_.all_epochs);
      const std::size_t per_epoch = epochs > 0 ? total / epochs : total;
      const std::size_t epoch = per_epoch > 0 ? std::min(done / per_epoch + 1, epochs) : 1;
      what = fmt::format("phase 2 epoch {}/{}", epoch, epochs);
      break;
    }
    case RunPhase::reembed: what = "re-embed"; break;
    case RunPhase::test: what = "test describe"; break;
  }
  const std::size_t steps = outline_.steps.size();
  if (done == 0) spdlog::debug("{} step {}/{} {}: starts, {} views", outline_.name, step_ + 1, steps, what, total);
  const std::string rate = unit && *unit > 0 ? fmt::format("{:.0f} views/s", 1.0 / *unit) : "– views/s";
  line_.show(fmt::format("{} step {}/{} {}: {}/{}, {}; ETA phase {}, step {}, run {}", outline_.name, step_ + 1, steps,
                         what, done, total, rate, format_duration(phase_left), format_duration(step_left),
                         format_duration(run_left)),
             done == 0);
}

experiment::PhaseProgress ProgressDisplay::begin(const experiment::RunOutline& outline) {
  progress_.reset();  // before the line it is on
  RunProgress& progress = progress_.emplace(line_.emplace(quiet_), outline);
  return {progress.reporter(RunPhase::describe), progress.reporter(RunPhase::features),
          progress.reporter(RunPhase::head),     progress.reporter(RunPhase::finetune),
          progress.reporter(RunPhase::reembed),  progress.reporter(RunPhase::test)};
}

void ProgressDisplay::step_done() { progress_->step_done(); }

}  // namespace ile::cli
