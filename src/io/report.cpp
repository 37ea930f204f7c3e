#include "ile/io/report.h"

#include "ile/eval/chart.h"
#include "ile/io/atomic_file.h"
#include "ile/io/results.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <optional>
#include <sstream>

namespace ile::io {

namespace {

struct Totals {
  double accuracy = 0;
  double train_seconds = 0;
  double test_seconds = 0;
  double stored_mb = 0;
};

Totals totals(const eval::RunRecord& record) {
  Totals t;
  for (const eval::StepRecord& s : record.steps) {
    t.train_seconds += s.train.describe + s.train.insert + s.train.update + s.train.reembed;
    t.test_seconds += s.evaluation.describe_seconds + s.evaluation.predict_seconds;
  }
  if (!record.steps.empty()) {
    t.accuracy = record.steps.back().evaluation.accuracy;
    t.stored_mb = record.steps.back().stored_bytes / 1e6;
  }
  return t;
}

std::string fixed(double value, int decimals) {
  char text[64];
  std::snprintf(text, sizeof text, "%.*f", decimals, value);
  return text;
}

double train_seconds(const eval::RunRecord& record) { return totals(record).train_seconds; }

eval::ContinualSummary continual(const eval::RunRecord& record) {
  return eval::summarize(eval::accuracy_matrix(record));
}

// A percentage, or "–" where the figure is undefined (a one-step run has no forgetting).
std::string percent_or_dash(const std::optional<double>& fraction) {
  return fraction ? fixed(100 * *fraction, 2) : "–";
}

std::string value_or_empty(const std::optional<double>& value) {
  if (!value) return "";
  std::ostringstream text;
  text << *value;
  return text.str();
}

// Mean and std over the runs where the figure is defined.
MeanStd defined_mean_std(const std::vector<std::optional<double>>& values) {
  std::vector<double> defined;
  for (const std::optional<double>& v : values)
    if (v) defined.push_back(*v);
  return mean_std(defined);
}

std::size_t most_steps(const std::vector<FoldRun>& folds) {
  std::size_t steps = 0;
  for (const FoldRun& fold : folds) steps = std::max(steps, fold.record.steps.size());
  return steps;
}

// Accuracy at `step` (from 0) of every fold that has it.
std::vector<double> accuracies_at(const std::vector<FoldRun>& folds, std::size_t step) {
  std::vector<double> values;
  for (const FoldRun& fold : folds)
    if (step < fold.record.steps.size()) values.push_back(fold.record.steps[step].evaluation.accuracy);
  return values;
}

std::size_t longest(const std::vector<ComparedRun>& runs) {
  std::size_t steps = 1;
  for (const ComparedRun& run : runs) steps = std::max(steps, run.record.steps.size());
  return steps;
}

}  // namespace

std::string comparison_markdown(const std::vector<ComparedRun>& runs, const std::string& title) {
  std::ostringstream md;
  md << "# " << title << "\n\n"
     << "| variant | acc (%) | std | forgetting (%) | BWT (%) | T train (s) | T test (s) | stored (MB) | network (MB) | "
        "peak RSS (MB) |\n"
     << "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const ComparedRun& run : runs) {
    const Totals t = totals(run.record);
    const eval::ContinualSummary summary = continual(run.record);
    md << "| " << run.name << " | " << fixed(100 * t.accuracy, 2) << " | – | " << percent_or_dash(summary.forgetting)
       << " | " << percent_or_dash(summary.bwt) << " | " << fixed(t.train_seconds, 1) << " | "
       << fixed(t.test_seconds, 1) << " | " << fixed(t.stored_mb, 2) << " | " << fixed(run.network_mb, 1) << " | "
       << fixed(run.peak_rss_mb, 0) << " |\n";
  }
  md << "\nOne run per variant, so no standard deviation (–). forgetting: mean over the earlier experiences of "
        "their best accuracy minus their last (Chaudhry et al. 2018); BWT: mean of their last accuracy minus the "
        "one just after they were learned (Lopez-Paz & Ranzato 2017); – for a one-step run. T train: describing, "
        "memory updates, finetuning and re-embedding; T test: evaluation after every step.\n";
  return md.str();
}

std::string comparison_csv(const std::vector<ComparedRun>& runs) {
  std::ostringstream csv;
  csv << "variant,accuracy,std,forgetting,bwt,train_seconds,test_seconds,stored_mb,network_mb,peak_rss_mb\n";
  for (const ComparedRun& run : runs) {
    const Totals t = totals(run.record);
    const eval::ContinualSummary summary = continual(run.record);
    csv << run.name << ',' << t.accuracy << ",," << value_or_empty(summary.forgetting) << ','
        << value_or_empty(summary.bwt) << ',' << t.train_seconds << ',' << t.test_seconds << ',' << t.stored_mb
        << ',' << run.network_mb << ',' << run.peak_rss_mb << '\n';
  }
  return csv.str();
}

cv::Mat accuracy_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title) {
  const std::size_t steps = longest(runs);
  std::vector<eval::Series> series;
  for (const ComparedRun& run : runs) {
    eval::Series s{run.name, {}, {}};
    if (run.record.steps.size() == 1 && steps > 1) {
      const double accuracy = 100 * run.record.steps.front().evaluation.accuracy;
      s.x = {1.0, static_cast<double>(steps)};
      s.y = {accuracy, accuracy};
    } else {
      for (const eval::StepRecord& step : run.record.steps) {
        s.x.push_back(step.step);
        s.y.push_back(100 * step.evaluation.accuracy);
      }
    }
    series.push_back(s);
  }
  return eval::render_line_chart({title, "training batches learned", "accuracy (%)", 0, 100}, series);
}

cv::Mat time_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title) {
  std::vector<eval::Series> series;
  for (const ComparedRun& run : runs) {
    eval::Series s{run.name, {}, {}};
    double total = 0;
    for (const eval::StepRecord& step : run.record.steps) {
      total += step.train.describe + step.train.insert + step.train.update + step.train.reembed +
               step.evaluation.describe_seconds + step.evaluation.predict_seconds;
      s.x.push_back(step.step);
      s.y.push_back(total);
    }
    series.push_back(s);
  }
  return eval::render_line_chart({title, "training batches learned", "train + test seconds (cumulative)", 0, 0},
                                 series);
}

void write_comparison(const std::filesystem::path& dir, const std::string& stem, const std::vector<ComparedRun>& runs,
                      const std::string& title, const std::string& accuracy_png, const std::string& time_png) {
  std::filesystem::create_directories(dir);
  write_png_atomically(dir / accuracy_png, accuracy_comparison_chart(runs, title));
  if (!time_png.empty()) write_png_atomically(dir / time_png, time_comparison_chart(runs, title));
  write_file_atomically(dir / (stem + ".csv"), comparison_csv(runs));
  write_file_atomically(dir / (stem + ".md"), comparison_markdown(runs, title));
}

MeanStd mean_std(const std::vector<double>& values) {
  MeanStd result;
  if (values.empty()) return result;
  for (double v : values) result.mean += v;
  result.mean /= static_cast<double>(values.size());
  if (values.size() < 2) return result;
  double squares = 0;
  for (double v : values) squares += (v - result.mean) * (v - result.mean);
  result.std = std::sqrt(squares / static_cast<double>(values.size() - 1));
  return result;
}

std::string folds_markdown(const std::vector<FoldRun>& folds, const std::string& title) {
  const std::size_t steps = most_steps(folds);
  std::ostringstream md;
  md << "# " << title << "\n\nAccuracy (%) per fold (held-out user) after each number of training users.\n\n| fold |";
  for (std::size_t s = 1; s <= steps; ++s) md << ' ' << s << " |";
  md << "\n|---|";
  for (std::size_t s = 0; s < steps; ++s) md << "---:|";
  md << '\n';
  for (const FoldRun& fold : folds) {
    md << "| " << fold.name << " |";
    for (std::size_t s = 0; s < steps; ++s)
      md << ' ' << (s < fold.record.steps.size() ? fixed(100 * fold.record.steps[s].evaluation.accuracy, 1) : "") << " |";
    md << '\n';
  }
  for (const bool average : {true, false}) {
    md << (average ? "| Avg |" : "| Std |");
    for (std::size_t s = 0; s < steps; ++s) {
      const MeanStd m = mean_std(accuracies_at(folds, s));
      md << ' ' << fixed(100 * (average ? m.mean : m.std), 1) << " |";
    }
    md << '\n';
  }
  std::vector<double> finals, seconds;
  for (const FoldRun& fold : folds) {
    if (!fold.record.steps.empty()) finals.push_back(fold.record.steps.back().evaluation.accuracy);
    seconds.push_back(train_seconds(fold.record));
  }
  const MeanStd final_accuracy = mean_std(finals);
  md << "\n| acc (%) | std | T train (s) |\n|---:|---:|---:|\n| " << fixed(100 * final_accuracy.mean, 1) << " | "
     << fixed(100 * final_accuracy.std, 1) << " | " << fixed(mean_std(seconds).mean, 1) << " |\n\n"
     << folds.size() << " folds. acc: mean final accuracy over folds; std: their sample standard deviation; "
        "T train: mean training seconds per fold (describing, memory updates, finetuning, re-embedding).\n";
  md << "\nContinual-learning figures per fold (%): average accuracy over the experiences, forgetting and BWT "
        "(README, \"Continual-learning metrics\").\n\n| fold | avg acc | forgetting | BWT |\n|---|---:|---:|---:|\n";
  std::vector<std::optional<double>> averages, forgettings, transfers;
  for (const FoldRun& fold : folds) {
    const eval::ContinualSummary summary = continual(fold.record);
    averages.push_back(summary.average_accuracy);
    forgettings.push_back(summary.forgetting);
    transfers.push_back(summary.bwt);
    md << "| " << fold.name << " | " << percent_or_dash(summary.average_accuracy) << " | "
       << percent_or_dash(summary.forgetting) << " | " << percent_or_dash(summary.bwt) << " |\n";
  }
  for (const bool average : {true, false}) {
    md << (average ? "| Avg |" : "| Std |");
    for (const auto* values : {&averages, &forgettings, &transfers}) {
      const MeanStd m = defined_mean_std(*values);
      md << ' ' << fixed(100 * (average ? m.mean : m.std), 2) << " |";
    }
    md << '\n';
  }
  return md.str();
}

std::string folds_csv(const std::vector<FoldRun>& folds) {
  std::ostringstream csv;
  csv << "fold,step,accuracy,train_seconds\n";
  for (const FoldRun& fold : folds)
    for (const eval::StepRecord& s : fold.record.steps)
      csv << fold.name << ',' << s.step << ',' << s.evaluation.accuracy << ','
          << s.train.describe + s.train.insert + s.train.update + s.train.reembed << '\n';
  return csv.str();
}

cv::Mat folds_chart(const std::vector<FoldRun>& folds, const std::string& title) {
  std::vector<eval::Series> series;
  for (const FoldRun& fold : folds) {
    eval::Series s{fold.name, {}, {}};
    for (const eval::StepRecord& step : fold.record.steps) {
      s.x.push_back(step.step);
      s.y.push_back(100 * step.evaluation.accuracy);
    }
    series.push_back(s);
  }
  eval::Series average{"average", {}, {}};
  for (std::size_t s = 0; s < most_steps(folds); ++s) {
    average.x.push_back(static_cast<double>(s + 1));
    average.y.push_back(100 * mean_std(accuracies_at(folds, s)).mean);
  }
  series.push_back(average);
  return eval::render_line_chart({title, "training users learned", "accuracy (%)", 0, 100}, series);
}

void write_folds(const std::filesystem::path& dir, const std::string& stem, const std::vector<FoldRun>& folds,
                 const std::string& title) {
  std::filesystem::create_directories(dir);
  write_png_atomically(dir / (stem + ".png"), folds_chart(folds, title));
  write_file_atomically(dir / (stem + ".csv"), folds_csv(folds));
  write_file_atomically(dir / (stem + ".md"), folds_markdown(folds, title));
}

}  // namespace ile::io
