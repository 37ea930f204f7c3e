#pragma once
#include "ile/eval/evaluator.h"

#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>

#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace ile::io {

// What a comparison shows of one run. It is read from the run's results.json (see results_json), so that
// `ile ablate` and `ile report` over the same folders give the same table.
struct RunSummary {
  std::vector<double> step_accuracy;  // after each step (steps 1, 2, ...)
  std::vector<double> step_seconds;   // train + test seconds of each step
  std::vector<double> step_train_seconds;
  double train_seconds = 0;
  double test_seconds = 0;
  double stored_mb = 0;
  double network_mb = 0;
  double peak_rss_mb = 0;
  std::optional<double> average_accuracy;  // over the experiences, where defined
  std::optional<double> forgetting;  // undefined for a one-step run
  std::optional<double> bwt;
  double accuracy() const { return step_accuracy.empty() ? 0 : step_accuracy.back(); }
};
// From a results.json document (its "steps", "final" and "memory"); throws std::runtime_error naming the
// missing or mistyped key.
RunSummary run_summary(const nlohmann::json& results);

// One row of a comparison: a variant (or probe) on the same stream, run once per seed.
struct ComparedRun {
  std::string name;
  std::vector<RunSummary> seeds;
};

// Whether two recorded configs ("config" of results.json) are one experiment, repeated (the experiment stage
// knows which keys are seeds and which change results).
using SameExperiment = std::function<bool(const nlohmann::json& first, const nlohmann::json& other)>;

// Runs (name, results.json document) on the same stream (results.json "stream", e.g. one MHRI fold) whose
// configs are `same` experiment form one row, in order of first appearance, named after their first run with a
// trailing "/seed-N" dropped.
std::vector<ComparedRun> group_by_config(const std::vector<std::pair<std::string, nlohmann::json>>& runs,
                                         const SameExperiment& same);

// Thesis Tables 8.2/8.3 with the memory columns of Table 8.4: runs (seeds), final accuracy and its sample std
// over the seeds (– for one), forgetting and BWT (mean ± std over seeds), then means of training and test
// seconds, stored MB, network MB, peak RSS MB.
std::string comparison_markdown(const std::vector<ComparedRun>& runs, const std::string& title);
std::string comparison_csv(const std::vector<ComparedRun>& runs);

// Mean accuracy per step, one line per row (like Figs. 8.2-8.4) with a band of ± one std where a row has
// several seeds; a row of one step (the offline variants) is drawn as a flat reference line.
cv::Mat accuracy_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title);
// Mean cumulative train + test seconds per step.
cv::Mat time_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title);

// Writes STEM.md, STEM.csv, and the charts `accuracy_png` and, if not empty, `time_png`, atomically.
void write_comparison(const std::filesystem::path& dir, const std::string& stem, const std::vector<ComparedRun>& runs,
                      const std::string& title, const std::string& accuracy_png, const std::string& time_png);

// One fold of a leave-one-user-out protocol: `name` is the held-out user.
struct FoldRun {
  std::string name;
  RunSummary summary;
};

// Mean and sample standard deviation (n - 1; 0 for one value).
struct MeanStd {
  double mean = 0;
  double std = 0;
};
MeanStd mean_std(const std::vector<double>& values);

// Thesis Table 7.2 (rows: folds by held-out user, columns: number of training users, then Avg and Std rows)
// followed by the Table 8.2 summary: final accuracy, its std over folds, mean training seconds per fold.
std::string folds_markdown(const std::vector<FoldRun>& folds, const std::string& title);
// One row per fold and step: fold,step,accuracy,train_seconds.
std::string folds_csv(const std::vector<FoldRun>& folds);
// Thesis Fig. 7.2: each fold's accuracy per step and their average.
cv::Mat folds_chart(const std::vector<FoldRun>& folds, const std::string& title);
// Writes STEM.md, STEM.csv and STEM.png atomically.
void write_folds(const std::filesystem::path& dir, const std::string& stem, const std::vector<FoldRun>& folds,
                 const std::string& title);

}  // namespace ile::io
