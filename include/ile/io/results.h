#pragma once
#include "ile/eval/evaluator.h"

#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>

#include <filesystem>
#include <string>

namespace ile::io {

// results.json: the `context` object (e.g. "config", "stream", "descriptor") plus "steps": [...] and
// "final": {...}.
nlohmann::json results_json(const eval::RunRecord& record, const nlohmann::json& context);
std::string steps_csv(const eval::RunRecord& record);
// Accuracy per step above the number of labels seen per step.
cv::Mat accuracy_chart(const eval::RunRecord& record, const std::string& title);

// R (eval::accuracy_matrix): a row per step, a column per experience with test samples ("experience_J").
std::string accuracy_matrix_csv(const eval::RunRecord& record);
// The latest step's confusion matrix: a row per true label, a column per predicted label and "unknown".
std::string confusion_csv(const eval::RunRecord& record);
cv::Mat accuracy_matrix_chart(const eval::RunRecord& record, const std::string& title);
cv::Mat confusion_chart(const eval::RunRecord& record, const std::string& title);
// The last step's accuracy per label present in the test set, with the label names.
cv::Mat per_class_chart(const eval::RunRecord& record, const std::string& title);

// Encodes `image` as PNG and writes it atomically; throws naming the path.
void write_png_atomically(const std::filesystem::path& path, const cv::Mat& image);

// Writes steps.csv, accuracy.png, accuracy_matrix.csv/.png, confusion.csv/.png, per_class.png and, last,
// results.json into `dir`, each atomically: results.json exists only for a run that finished. Returns the
// results.json document.
nlohmann::json write_run_outputs(const std::filesystem::path& dir, const eval::RunRecord& record,
                                 const nlohmann::json& context, const std::string& chart_title);

}  // namespace ile::io
