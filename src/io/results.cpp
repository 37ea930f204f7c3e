#include "ile/io/results.h"

#include "ile/eval/chart.h"
#include "ile/io/atomic_file.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <sstream>

namespace ile::io {

namespace {

double train_seconds(const eval::StepRecord& step) {
  return step.train.describe + step.train.insert + step.train.update + step.train.reembed;
}

double test_seconds(const eval::StepRecord& step) {
  return step.evaluation.describe_seconds + step.evaluation.predict_seconds;
}

nlohmann::json step_json(const eval::StepRecord& step) {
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
          {"test_subsample", step.test_subsample}};
  if (step.subsampled) json["accuracy_subsampled"] = step.subsampled->accuracy;
  return json;
}

}  // namespace

nlohmann::json results_json(const eval::RunRecord& record, const nlohmann::json& context) {
  nlohmann::json steps = nlohmann::json::array();
  double train = 0, test = 0;
  for (const eval::StepRecord& step : record.steps) {
    steps.push_back(step_json(step));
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
  eval::Series accuracy{"accuracy", {}, {}}, labels{"seen labels", {}, {}};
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

void write_png_atomically(const std::filesystem::path& path, const cv::Mat& image) {
  std::vector<unsigned char> png;
  if (!cv::imencode(".png", image, png)) throw std::runtime_error(path.string() + ": cannot encode the image");
  write_file_atomically(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

void write_run_outputs(const std::filesystem::path& dir, const eval::RunRecord& record, const nlohmann::json& context,
                       const std::string& chart_title) {
  std::filesystem::create_directories(dir);
  write_file_atomically(dir / "steps.csv", steps_csv(record));
  write_png_atomically(dir / "accuracy.png", accuracy_chart(record, chart_title));
  write_file_atomically(dir / "results.json", results_json(record, context).dump(2) + "\n");
}

}  // namespace ile::io
