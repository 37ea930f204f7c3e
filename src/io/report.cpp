#include "ile/io/report.h"

#include "ile/eval/chart.h"
#include "ile/io/atomic_file.h"
#include "ile/io/checkpoint.h"
#include "ile/io/csv.h"
#include "ile/io/results.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <functional>
#include <limits>
#include <stdexcept>
#include <optional>
#include <sstream>

namespace ile::io {

namespace {

std::string fixed(double value, int decimals) {
  char text[64];
  std::snprintf(text, sizeof text, "%.*f", decimals, value);
  return text;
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

// Mean and std over the runs where a figure is defined, and how many those are.
struct DefinedMeanStd {
  MeanStd value;
  std::size_t runs = 0;
};

// nullopt where the figure is defined for no run.
std::optional<DefinedMeanStd> defined_mean_std(const std::vector<std::optional<double>>& values) {
  std::vector<double> defined;
  for (const std::optional<double>& v : values)
    if (v) defined.push_back(*v);
  if (defined.empty()) return std::nullopt;
  return DefinedMeanStd{mean_std(defined), defined.size()};
}

std::size_t most_steps(const std::vector<FoldRun>& folds) {
  std::size_t steps = 0;
  for (const FoldRun& fold : folds) steps = std::max(steps, fold.summary.step_accuracy.size());
  return steps;
}

// Accuracy at `step` (from 0) of every fold that has it.
std::vector<double> accuracies_at(const std::vector<FoldRun>& folds, std::size_t step) {
  std::vector<double> values;
  for (const FoldRun& fold : folds)
    if (step < fold.summary.step_accuracy.size()) values.push_back(fold.summary.step_accuracy[step]);
  return values;
}

// The figures of a comparison row: each over the row's seeds.
struct RowFigures {
  MeanStd accuracy;
  std::optional<DefinedMeanStd> forgetting;
  std::optional<DefinedMeanStd> bwt;
  double train_seconds = 0;
  double test_seconds = 0;
  double stored_mb = 0;
  double network_mb = 0;
  double peak_rss_mb = 0;
};

RowFigures row_figures(const ComparedRun& run) {
  std::vector<double> accuracy, train, test, stored, network, rss;
  std::vector<std::optional<double>> forgetting, bwt;
  for (const RunSummary& seed : run.seeds) {
    accuracy.push_back(seed.accuracy());
    train.push_back(seed.train_seconds);
    test.push_back(seed.test_seconds);
    stored.push_back(seed.stored_mb);
    network.push_back(seed.network_mb);
    rss.push_back(seed.peak_rss_mb);
    forgetting.push_back(seed.forgetting);
    bwt.push_back(seed.bwt);
  }
  return {mean_std(accuracy),          defined_mean_std(forgetting), defined_mean_std(bwt), mean_std(train).mean,
          mean_std(test).mean,         mean_std(stored).mean,        mean_std(network).mean, mean_std(rss).mean};
}

// "mean" where one run defines the figure, "mean ± std" where several do, "–" where none does; in %.
std::string percent_mean_std(const std::optional<DefinedMeanStd>& figure) {
  if (!figure) return "–";
  return fixed(100 * figure->value.mean, 2) + (figure->runs > 1 ? " ± " + fixed(100 * figure->value.std, 2) : "");
}

// Per step (from 0), the mean and std over the seeds that have the step, of `values` of each seed.
std::vector<MeanStd> per_step(const ComparedRun& run, const std::function<std::vector<double>(const RunSummary&)>& values) {
  std::vector<std::vector<double>> at;
  for (const RunSummary& seed : run.seeds) {
    const std::vector<double> v = values(seed);
    if (at.size() < v.size()) at.resize(v.size());
    for (std::size_t i = 0; i < v.size(); ++i) at[i].push_back(v[i]);
  }
  std::vector<MeanStd> result;
  for (const std::vector<double>& step : at) result.push_back(mean_std(step));
  return result;
}

std::size_t longest(const std::vector<ComparedRun>& runs) {
  std::size_t steps = 1;
  for (const ComparedRun& run : runs)
    for (const RunSummary& seed : run.seeds) steps = std::max(steps, seed.step_accuracy.size());
  return steps;
}

const nlohmann::json& member(const nlohmann::json& object, const std::string& key, const std::string& where) {
  if (!object.is_object() || !object.contains(key)) throw std::runtime_error("results.json: no " + where + key);
  return object.at(key);
}

double number(const nlohmann::json& object, const std::string& key, const std::string& where) {
  const nlohmann::json& value = member(object, key, where);
  if (!value.is_number()) throw std::runtime_error("results.json: " + where + key + " is not a number");
  return value.get<double>();
}

// number(), refused outside [low, high] (which also refuses NaN).
double number_in(const nlohmann::json& object, const std::string& key, const std::string& where, double low,
                 double high) {
  const double value = number(object, key, where);
  if (!(value >= low && value <= high))
    throw std::runtime_error("results.json: " + where + key + " is " + member(object, key, where).dump() +
                             ", outside [" + nlohmann::json(low).dump() + ", " + nlohmann::json(high).dump() + "]");
  return value;
}

std::optional<double> number_or_null(const nlohmann::json& object, const std::string& key, const std::string& where,
                                     double low, double high) {
  if (member(object, key, where).is_null()) return std::nullopt;
  return number_in(object, key, where, low, high);
}

// Seconds and megabytes: finite and not negative.
constexpr double kMost = std::numeric_limits<double>::max();

std::string without_seed_folder(const std::string& name) {
  const std::size_t slash = name.find_last_of('/');
  const std::string last = slash == std::string::npos ? name : name.substr(slash + 1);
  if (last.rfind("seed-", 0) != 0 || last.size() == 5 ||
      last.find_first_not_of("0123456789", 5) != std::string::npos || slash == std::string::npos)
    return name;
  return name.substr(0, slash);
}

}  // namespace

RunSummary run_summary(const nlohmann::json& results) {
  RunSummary summary;
  const nlohmann::json& steps = member(results, "steps", "");
  if (!steps.is_array() || steps.empty()) throw std::runtime_error("results.json: steps is not an array of steps");
  for (const nlohmann::json& step : steps) {
    summary.step_accuracy.push_back(number_in(step, "accuracy", "steps[].", 0, 1));
    const nlohmann::json& seconds = member(step, "seconds", "steps[].");
    double train = 0, test = 0;
    for (const char* key : {"describe", "insert", "update", "reembed"})
      train += number_in(seconds, key, "steps[].seconds.", 0, kMost);
    for (const char* key : {"test_describe", "test_predict"}) test += number_in(seconds, key, "steps[].seconds.", 0, kMost);
    summary.train_seconds += train;
    summary.test_seconds += test;
    summary.step_seconds.push_back(train + test);
    summary.step_train_seconds.push_back(train);
  }
  const nlohmann::json& final_result = member(results, "final", "");
  if (final_result.contains("average_accuracy"))  // results.json of an ILE before it recorded none
    summary.average_accuracy = number_or_null(final_result, "average_accuracy", "final.", 0, 1);
  summary.forgetting = number_or_null(final_result, "forgetting", "final.", -1, 1);
  summary.bwt = number_or_null(final_result, "bwt", "final.", -1, 1);
  const nlohmann::json& memory = member(results, "memory", "");
  summary.stored_mb = number_in(memory, "stored_mb", "memory.", 0, kMost);
  summary.network_mb = number_in(memory, "network_mb", "memory.", 0, kMost);
  summary.peak_rss_mb = number_in(memory, "peak_rss_mb", "memory.", 0, kMost);
  return summary;
}

std::vector<ComparedRun> group_by_config(const std::vector<std::pair<std::string, nlohmann::json>>& runs,
                                         const SameExperiment& same) {
  std::vector<ComparedRun> groups;
  std::vector<const nlohmann::json*> group_results;
  for (const auto& [name, results] : runs) {
    const nlohmann::json& config = member(results, "config", "");
    std::size_t g = 0;
    for (; g < groups.size(); ++g) {
      const nlohmann::json& first = *group_results[g];
      if (first.value("stream", nlohmann::json()) != results.value("stream", nlohmann::json())) continue;
      if (same(first.at("config"), config)) break;
    }
    if (g == groups.size()) {
      groups.push_back({without_seed_folder(name), {}});
      group_results.push_back(&results);
    }
    groups[g].seeds.push_back(run_summary(results));
  }
  return groups;
}

std::string comparison_markdown(const std::vector<ComparedRun>& runs, const std::string& title) {
  std::ostringstream md;
  md << "# " << title << "\n\n"
     << "| variant | runs | acc (%) | std | forgetting (%) | BWT (%) | T train (s) | T test (s) | stored (MB) | "
        "network (MB) | peak RSS (MB) |\n"
     << "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const ComparedRun& run : runs) {
    const RowFigures f = row_figures(run);
    const std::size_t n = run.seeds.size();
    md << "| " << run.name << " | " << n << " | " << fixed(100 * f.accuracy.mean, 2) << " | "
       << (n > 1 ? fixed(100 * f.accuracy.std, 2) : "–") << " | " << percent_mean_std(f.forgetting) << " | "
       << percent_mean_std(f.bwt) << " | " << fixed(f.train_seconds, 1) << " | " << fixed(f.test_seconds, 1)
       << " | " << fixed(f.stored_mb, 2) << " | " << fixed(f.network_mb, 1) << " | " << fixed(f.peak_rss_mb, 0)
       << " |\n";
  }
  md << "\nruns: seeds per row (`--seeds N` moves every seed key together); acc: mean final "
        "accuracy; std: its sample standard deviation over the seeds (– for one run). forgetting: mean over the "
        "earlier experiences of their best accuracy minus their last (Chaudhry et al. 2018); BWT: mean of their "
        "last accuracy minus the one just after they were learned (Lopez-Paz & Ranzato 2017); mean ± std over "
        "the seeds, – for a one-step run. T train: describing, memory updates, finetuning and re-embedding; "
        "T test: evaluation after every step; these and the memory columns are means over the seeds.\n";
  return md.str();
}

std::string comparison_csv(const std::vector<ComparedRun>& runs) {
  std::ostringstream csv;
  csv << "variant,runs,accuracy,std,forgetting,forgetting_std,bwt,bwt_std,train_seconds,test_seconds,stored_mb,"
         "network_mb,peak_rss_mb\n";
  const auto mean = [](const std::optional<DefinedMeanStd>& m) {
    return value_or_empty(m ? std::optional(m->value.mean) : std::nullopt);
  };
  const auto std_of = [](const std::optional<DefinedMeanStd>& m) {
    return value_or_empty(m && m->runs > 1 ? std::optional(m->value.std) : std::nullopt);
  };
  for (const ComparedRun& run : runs) {
    const RowFigures f = row_figures(run);
    const std::size_t n = run.seeds.size();
    csv << csv_field(run.name) << ',' << n << ',' << f.accuracy.mean << ','
        << value_or_empty(n > 1 ? std::optional(f.accuracy.std) : std::nullopt) << ',' << mean(f.forgetting) << ','
        << std_of(f.forgetting) << ',' << mean(f.bwt) << ',' << std_of(f.bwt) << ',' << f.train_seconds << ',' << f.test_seconds << ','
        << f.stored_mb << ',' << f.network_mb << ',' << f.peak_rss_mb << '\n';
  }
  return csv.str();
}

cv::Mat accuracy_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title) {
  const std::size_t steps = longest(runs);
  std::vector<eval::Series> series;
  for (const ComparedRun& run : runs) {
    const std::vector<MeanStd> accuracy = per_step(run, [](const RunSummary& s) { return s.step_accuracy; });
    eval::Series s{run.name, {}, {}, {}};
    const bool banded = run.seeds.size() > 1;
    if (accuracy.size() == 1 && steps > 1) {
      s.x = {1.0, static_cast<double>(steps)};
      s.y = {100 * accuracy[0].mean, 100 * accuracy[0].mean};
      if (banded) s.band = {100 * accuracy[0].std, 100 * accuracy[0].std};
    } else {
      for (std::size_t i = 0; i < accuracy.size(); ++i) {
        s.x.push_back(static_cast<double>(i + 1));
        s.y.push_back(100 * accuracy[i].mean);
        if (banded) s.band.push_back(100 * accuracy[i].std);
      }
    }
    series.push_back(s);
  }
  return eval::render_line_chart({title, "training batches learned", "accuracy (%)", 0, 100}, series);
}

cv::Mat time_comparison_chart(const std::vector<ComparedRun>& runs, const std::string& title) {
  std::vector<eval::Series> series;
  for (const ComparedRun& run : runs) {
    const std::vector<MeanStd> seconds = per_step(run, [](const RunSummary& summary) {
      std::vector<double> cumulative;
      double total = 0;
      for (double s : summary.step_seconds) cumulative.push_back(total += s);
      return cumulative;
    });
    eval::Series s{run.name, {}, {}, {}};
    for (std::size_t i = 0; i < seconds.size(); ++i) {
      s.x.push_back(static_cast<double>(i + 1));
      s.y.push_back(seconds[i].mean);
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
      md << ' ' << (s < fold.summary.step_accuracy.size() ? fixed(100 * fold.summary.step_accuracy[s], 1) : "") << " |";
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
    if (!fold.summary.step_accuracy.empty()) finals.push_back(fold.summary.accuracy());
    seconds.push_back(fold.summary.train_seconds);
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
    const RunSummary& summary = fold.summary;
    averages.push_back(summary.average_accuracy);
    forgettings.push_back(summary.forgetting);
    transfers.push_back(summary.bwt);
    md << "| " << fold.name << " | " << percent_or_dash(summary.average_accuracy) << " | "
       << percent_or_dash(summary.forgetting) << " | " << percent_or_dash(summary.bwt) << " |\n";
  }
  for (const bool average : {true, false}) {
    md << (average ? "| Avg |" : "| Std |");
    for (const auto* values : {&averages, &forgettings, &transfers}) {
      const std::optional<DefinedMeanStd> m = defined_mean_std(*values);
      md << ' ' << (m ? fixed(100 * (average ? m->value.mean : m->value.std), 2) : "–") << " |";
    }
    md << '\n';
  }
  return md.str();
}

std::string folds_csv(const std::vector<FoldRun>& folds) {
  std::ostringstream csv;
  csv << "fold,step,accuracy,train_seconds\n";
  for (const FoldRun& fold : folds)
    for (std::size_t s = 0; s < fold.summary.step_accuracy.size(); ++s)
      csv << fold.name << ',' << s + 1 << ',' << fold.summary.step_accuracy[s] << ','
          << fold.summary.step_train_seconds[s] << '\n';
  return csv.str();
}

cv::Mat folds_chart(const std::vector<FoldRun>& folds, const std::string& title) {
  std::vector<eval::Series> series;
  for (const FoldRun& fold : folds) {
    eval::Series s{fold.name, {}, {}, {}};
    for (std::size_t step = 0; step < fold.summary.step_accuracy.size(); ++step) {
      s.x.push_back(static_cast<double>(step + 1));
      s.y.push_back(100 * fold.summary.step_accuracy[step]);
    }
    series.push_back(s);
  }
  eval::Series average{"average", {}, {}, {}};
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
