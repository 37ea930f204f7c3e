#include "ile/io/results.h"

#include "ile/eval/chart.h"
#include "ile/io/atomic_file.h"
#include "ile/io/csv.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cstdio>
#include <optional>
#include <sstream>

namespace ile::io {

namespace {

double train_seconds(const eval::StepRecord& step) {
  return step.train.describe + step.train.insert + step.train.update + step.train.reembed;
}

double test_seconds(const eval::StepRecord& step) {
  return step.evaluation.describe_seconds + step.evaluation.predict_seconds;
}

nlohmann::json optional_json(const std::optional<double>& value) {
  return value ? nlohmann::json(*value) : nlohmann::json(nullptr);
}

nlohmann::json tally_json(const eval::Tally& tally) {
  return {{"accuracy", optional_json(tally.accuracy())}, {"correct", tally.correct}, {"tested", tally.total}};
}

// Experiences are numbered from 1, as steps are; only those with test samples are listed.
nlohmann::json per_experience_json(const eval::StepScores& scores) {
  nlohmann::json list = nlohmann::json::array();
  for (std::size_t j = 0; j < scores.per_experience.size(); ++j) {
    if (scores.per_experience[j].total == 0) continue;
    nlohmann::json entry = tally_json(scores.per_experience[j]);
    entry["experience"] = j + 1;
    list.push_back(entry);
  }
  return list;
}

nlohmann::json per_label_json(const eval::StepScores& scores, const std::vector<std::string>& names) {
  nlohmann::json list = nlohmann::json::array();
  for (std::size_t label = 0; label < scores.per_label.size(); ++label) {
    if (scores.per_label[label].total == 0) continue;
    nlohmann::json entry = tally_json(scores.per_label[label]);
    entry["label"] = label < names.size() ? names[label] : "label " + std::to_string(label);
    list.push_back(entry);
  }
  return list;
}

nlohmann::json confusion_json(const eval::RunRecord& record) {
  const eval::ConfusionMatrix& confusion = record.confusion;
  nlohmann::json counts = nlohmann::json::array();
  for (std::size_t truth = 0; truth < confusion.labels(); ++truth) {
    nlohmann::json row = nlohmann::json::array();
    for (std::size_t predicted = 0; predicted <= confusion.labels(); ++predicted)
      row.push_back(confusion.count(truth, predicted));
    counts.push_back(row);
  }
  nlohmann::json columns = record.label_names;
  columns.push_back("unknown");
  return {{"rows", record.label_names}, {"columns", columns}, {"counts", counts}};
}

// Which labels each experience first taught.
nlohmann::json experiences_json(const eval::RunRecord& record) {
  std::vector<std::vector<std::string>> taught;
  for (std::size_t label = 0; label < record.experience_of_label.size(); ++label) {
    const int experience = record.experience_of_label[label];
    if (experience < 0) continue;
    if (taught.size() <= static_cast<std::size_t>(experience)) taught.resize(experience + 1);
    taught[experience].push_back(record.label_names.at(label));
  }
  nlohmann::json list = nlohmann::json::array();
  for (std::size_t j = 0; j < taught.size(); ++j)
    if (!taught[j].empty()) list.push_back({{"experience", j + 1}, {"labels", taught[j]}});
  return list;
}

// The columns of R worth showing: experiences with test samples in the last row (so in every row from theirs).
std::vector<std::size_t> scored_experiences(const eval::AccuracyMatrix& R) {
  std::vector<std::size_t> columns;
  if (R.empty()) return columns;
  for (std::size_t j = 0; j < R.back().size(); ++j)
    if (R.back()[j]) columns.push_back(j);
  return columns;
}

std::string percent(double fraction) {
  char text[16];
  std::snprintf(text, sizeof text, "%.0f", 100 * fraction);
  return text;
}

nlohmann::json step_json(const eval::StepRecord& step, const std::vector<std::string>& label_names) {
  nlohmann::json json = {{"step", step.step},
          {"seen_samples", step.seen_samples},
          {"seen_labels", step.seen_labels},
          {"accuracy", step.evaluation.accuracy},
          {"correct", step.evaluation.correct},
          {"tested", step.evaluation.total},
          {"unknown", step.evaluation.unknown},
          {"clusters", step.clusters},
          {"stored_bytes", step.stored_bytes},
          {"seconds",
           {{"describe", step.train.describe},
            {"insert", step.train.insert},
            {"update", step.train.update},
            {"reembed", step.train.reembed},
            {"test_describe", step.evaluation.describe_seconds},
            {"test_predict", step.evaluation.predict_seconds}}},
          {"test_subsample", step.test_subsample},
          {"seen_accuracy", optional_json(step.evaluation.scores.seen.accuracy())},
          {"unknown_rate",
           step.evaluation.total ? double(step.evaluation.unknown) / double(step.evaluation.total) : 0.0},
          {"per_experience", per_experience_json(step.evaluation.scores)},
          {"per_label", per_label_json(step.evaluation.scores, label_names)}};
  if (step.subsampled) json["accuracy_subsampled"] = step.subsampled->accuracy;
  return json;
}

}  // namespace

nlohmann::json results_json(const eval::RunRecord& record, const nlohmann::json& context) {
  nlohmann::json steps = nlohmann::json::array();
  double train = 0, test = 0;
  for (const eval::StepRecord& step : record.steps) {
    steps.push_back(step_json(step, record.label_names));
    train += train_seconds(step);
    test += test_seconds(step);
  }
  nlohmann::json final_result = {{"train_seconds", train}, {"test_seconds", test}, {"seconds", record.seconds},
                                 {"steps", record.steps.size()}};
  if (!record.steps.empty()) {
    const eval::StepRecord& last = record.steps.back();
    final_result.update({{"accuracy", last.evaluation.accuracy},
                         {"seen_samples", last.seen_samples},
                         {"seen_labels", last.seen_labels},
                         {"clusters", last.clusters},
                         {"stored_bytes", last.stored_bytes},
                         {"test_subsample", last.test_subsample}});
    if (last.subsampled) final_result["accuracy_subsampled"] = last.subsampled->accuracy;
    const eval::ContinualSummary summary = eval::summarize(eval::accuracy_matrix(record));
    final_result.update({{"average_accuracy", optional_json(summary.average_accuracy)},
                         {"forgetting", optional_json(summary.forgetting)},
                         {"bwt", optional_json(summary.bwt)},
                         {"experiences", experiences_json(record)},
                         {"per_label", per_label_json(last.evaluation.scores, record.label_names)},
                         {"confusion", confusion_json(record)}});
  }
  nlohmann::json results = context;
  results["steps"] = steps;
  results["final"] = final_result;
  return results;
}

std::string steps_csv(const eval::RunRecord& record) {
  std::ostringstream csv;
  csv << "step,seen_samples,seen_labels,accuracy,clusters,stored_bytes,describe_s,insert_s,update_s,reembed_s,"
         "test_describe_s,test_predict_s,tested,test_subsample,accuracy_subsampled\n";
  for (const eval::StepRecord& s : record.steps) {
    csv << s.step << ',' << s.seen_samples << ',' << s.seen_labels << ',' << s.evaluation.accuracy << ','
        << s.clusters << ',' << s.stored_bytes << ',' << s.train.describe << ',' << s.train.insert << ','
        << s.train.update << ',' << s.train.reembed << ',' << s.evaluation.describe_seconds << ','
        << s.evaluation.predict_seconds << ',' << s.evaluation.total << ',' << s.test_subsample << ',';
    if (s.subsampled) csv << s.subsampled->accuracy;
    csv << '\n';
  }
  return csv.str();
}

cv::Mat accuracy_chart(const eval::RunRecord& record, const std::string& title) {
  eval::Series accuracy{"accuracy", {}, {}, {}}, labels{"seen labels", {}, {}, {}};
  for (const eval::StepRecord& s : record.steps) {
    accuracy.x.push_back(s.step);
    accuracy.y.push_back(100.0 * s.evaluation.accuracy);
    labels.x.push_back(s.step);
    labels.y.push_back(static_cast<double>(s.seen_labels));
  }
  eval::ChartSpec top{title, "training batches learned", "accuracy (%)", 0, 100};
  eval::ChartSpec bottom{"", "training batches learned", "labels seen", 0, 0};
  bottom.height = 220;
  cv::Mat chart;
  cv::vconcat(eval::render_line_chart(top, {accuracy}), eval::render_line_chart(bottom, {labels}), chart);
  return chart;
}

std::string accuracy_matrix_csv(const eval::RunRecord& record) {
  const eval::AccuracyMatrix R = eval::accuracy_matrix(record);
  const std::vector<std::size_t> columns = scored_experiences(R);
  std::ostringstream csv;
  csv << "step";
  for (std::size_t j : columns) csv << ",experience_" << j + 1;
  csv << '\n';
  for (std::size_t i = 0; i < R.size(); ++i) {
    csv << record.steps[i].step;
    for (std::size_t j : columns) {
      csv << ',';
      if (j < R[i].size() && R[i][j]) csv << *R[i][j];
    }
    csv << '\n';
  }
  return csv.str();
}

std::string confusion_csv(const eval::RunRecord& record) {
  const eval::ConfusionMatrix& confusion = record.confusion;
  std::ostringstream csv;
  csv << "true \\ predicted";
  for (std::size_t label = 0; label < confusion.labels(); ++label)
    csv << ',' << csv_field(record.label_names.at(label));
  csv << ",unknown\n";
  for (std::size_t truth = 0; truth < confusion.labels(); ++truth) {
    csv << csv_field(record.label_names.at(truth));
    for (std::size_t predicted = 0; predicted <= confusion.labels(); ++predicted)
      csv << ',' << confusion.count(truth, predicted);
    csv << '\n';
  }
  return csv.str();
}

cv::Mat accuracy_matrix_chart(const eval::RunRecord& record, const std::string& title) {
  const eval::AccuracyMatrix R = eval::accuracy_matrix(record);
  const std::vector<std::size_t> columns = scored_experiences(R);
  eval::HeatmapSpec spec{title, "after step", "accuracy (%) on experience", {}, {}};
  std::vector<std::vector<std::optional<double>>> values;
  std::vector<std::vector<std::string>> text;
  for (std::size_t i = 0; i < R.size(); ++i) {
    spec.rows.push_back(std::to_string(record.steps[i].step));
    auto& row = values.emplace_back();
    auto& row_text = text.emplace_back();
    for (std::size_t j : columns) {
      const std::optional<double> value = j < R[i].size() ? R[i][j] : std::nullopt;
      row.push_back(value);
      row_text.push_back(value ? percent(*value) : "");
    }
  }
  for (std::size_t j : columns) spec.columns.push_back(std::to_string(j + 1));
  return eval::render_heatmap(spec, values, text);
}

cv::Mat confusion_chart(const eval::RunRecord& record, const std::string& title) {
  const eval::ConfusionMatrix& confusion = record.confusion;
  eval::HeatmapSpec spec{title, "true label", "predicted label (colour: share of the row)", record.label_names,
                         record.label_names};
  spec.columns.push_back("unknown");
  std::vector<std::vector<std::optional<double>>> values;
  std::vector<std::vector<std::string>> text;
  for (std::size_t truth = 0; truth < confusion.labels(); ++truth) {
    std::size_t row_total = 0;
    for (std::size_t predicted = 0; predicted <= confusion.labels(); ++predicted)
      row_total += confusion.count(truth, predicted);
    auto& row = values.emplace_back();
    auto& row_text = text.emplace_back();
    for (std::size_t predicted = 0; predicted <= confusion.labels(); ++predicted) {
      const std::size_t count = confusion.count(truth, predicted);
      row.push_back(row_total ? std::optional<double>(double(count) / double(row_total)) : std::nullopt);
      row_text.push_back(count ? std::to_string(count) : "");
    }
  }
  return eval::render_heatmap(spec, values, text);
}

cv::Mat per_class_chart(const eval::RunRecord& record, const std::string& title) {
  std::vector<std::string> names;
  std::vector<double> accuracies;
  if (!record.steps.empty()) {
    const eval::StepScores& scores = record.steps.back().evaluation.scores;
    for (std::size_t label = 0; label < scores.per_label.size(); ++label)
      if (const std::optional<double> accuracy = scores.per_label[label].accuracy()) {
        names.push_back(record.label_names.at(label));
        accuracies.push_back(100 * *accuracy);
      }
  }
  return eval::render_bar_chart({title, "", "accuracy (%)", 0, 100}, names, accuracies);
}

void write_png_atomically(const std::filesystem::path& path, const cv::Mat& image) {
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", image, png)) throw std::runtime_error(path.string() + ": cannot encode the image");
  write_file_atomically(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

nlohmann::json write_run_outputs(const std::filesystem::path& dir, const eval::RunRecord& record,
                                 const nlohmann::json& context, const std::string& chart_title) {
  std::filesystem::create_directories(dir);
  write_file_atomically(dir / "steps.csv", steps_csv(record));
  write_png_atomically(dir / "accuracy.png", accuracy_chart(record, chart_title));
  write_file_atomically(dir / "accuracy_matrix.csv", accuracy_matrix_csv(record));
  write_file_atomically(dir / "confusion.csv", confusion_csv(record));
  write_png_atomically(dir / "accuracy_matrix.png", accuracy_matrix_chart(record, "accuracy matrix: " + chart_title));
  write_png_atomically(dir / "confusion.png", confusion_chart(record, "confusion, last step: " + chart_title));
  write_png_atomically(dir / "per_class.png", per_class_chart(record, "accuracy per class, last step: " + chart_title));
  nlohmann::json results = results_json(record, context);
  write_file_atomically(dir / "results.json", results.dump(2) + "\n");
  return results;
}

}  // namespace ile::io
