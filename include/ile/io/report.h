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

}  // namespace ile::io
