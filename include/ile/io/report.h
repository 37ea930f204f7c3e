#pragma once
#include "ile/eval/evaluator.h"

#include <opencv2/core/mat.hpp>

#include <filesystem>
#include <string>
#include <vector>

namespace ile::io {

// One row of a comparison: a variant (or probe) learned on the same stream.
struct ComparedRun {
  std::string name;
  eval::RunRecord record;
  double network_mb = 0;
  double peak_rss_mb = 0;
};

// Thesis Tables 8.2/8.3 with the memory columns of Table 8.4: final accuracy, its std over runs (– for one),
// training and test seconds, stored MB, network MB, peak RSS MB.
std::string comparison_markdown(const std::vector<ComparedRun>& runs, const std::string& title);
std::string comparison_csv(const std::vector<ComparedRun>& runs);

// Accuracy per step, one line per run (like Figs. 8.2-8.4); a run of one step (the offline variants) is drawn as
// a flat reference line across the other runs' steps.
cv::Mat accuracy_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title);
// Cumulative train + test seconds per step.
cv::Mat time_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title);

// Writes STEM.md, STEM.csv, and the charts `accuracy_png` and, if not empty, `time_png`, atomically.
void write_comparison(const std::filesystem::path& dir, const std::string& stem, const std::vector<ComparedRun>& runs,
                      const std::string& title, const std::string& accuracy_png, const std::string& time_png);

// One fold of a leave-one-user-out protocol: `name` is the held-out user.
struct FoldRun {
  std::string name;
  eval::RunRecord record;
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
