#pragma once
#include "ile/eval/evaluator.h"

#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>

#include <filesystem>
#include <string>

namespace ile::io {

// results.json: {"config": ..., "stream": ..., "steps": [...], "final": {...}}.
nlohmann::json results_json(const eval::RunRecord& record, const nlohmann::json& config,
                            const std::string& stream_description);
std::string steps_csv(const eval::RunRecord& record);
// Accuracy per step above the number of labels seen per step.
cv::Mat accuracy_chart(const eval::RunRecord& record, const std::string& title);

// Writes steps.csv, accuracy.png and, last, results.json into `dir`, each atomically: results.json exists only
// for a run that finished.
void write_run_outputs(const std::filesystem::path& dir, const eval::RunRecord& record,
                       const nlohmann::json& config, const std::string& stream_description);

}  // namespace ile::io
