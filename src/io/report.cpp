#include "ile/io/report.h"

#include "ile/eval/chart.h"
#include "ile/io/atomic_file.h"
#include "ile/io/results.h"

#include <algorithm>
#include <cstdio>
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

std::size_t longest(const std::vector<ComparedRun>& runs) {
  std::size_t steps = 1;
  for (const ComparedRun& run : runs) steps = std::max(steps, run.record.steps.size());
  return steps;
}

}  // namespace

std::string comparison_markdown(const std::vector<ComparedRun>& runs, const std::string& title) {
  std::ostringstream md;
  md << "# " << title << "\n\n"
     << "| variant | acc (%) | std | T train (s) | T test (s) | stored (MB) | network (MB) | peak RSS (MB) |\n"
     << "|---|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const ComparedRun& run : runs) {
    const Totals t = totals(run.record);
    md << "| " << run.name << " | " << fixed(100 * t.accuracy, 2) << " | – | " << fixed(t.train_seconds, 1) << " | "
       << fixed(t.test_seconds, 1) << " | " << fixed(t.stored_mb, 2) << " | " << fixed(run.network_mb, 1) << " | "
       << fixed(run.peak_rss_mb, 0) << " |\n";
  }
  md << "\nOne run per variant, so no standard deviation (–). T train: describing, memory updates, finetuning "
        "and re-embedding; T test: evaluation after every step.\n";
  return md.str();
}

std::string comparison_csv(const std::vector<ComparedRun>& runs) {
  std::ostringstream csv;
  csv << "variant,accuracy,std,train_seconds,test_seconds,stored_mb,network_mb,peak_rss_mb\n";
  for (const ComparedRun& run : runs) {
    const Totals t = totals(run.record);
    csv << run.name << ',' << t.accuracy << ",," << t.train_seconds << ',' << t.test_seconds << ',' << t.stored_mb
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

}  // namespace ile::io
